//! The error type of `flowhoi-hoi-repr`.
//!
//! Every variant names what was wrong and where (a file, a field, an index), so that a user who
//! feeds a malformed file or a wrong shape can fix it without a debugger.

use std::path::PathBuf;

/// Everything that can go wrong in this crate.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// A buffer or array had the wrong shape.
    #[error("{what}: expected shape {expected}, got {got}")]
    ShapeMismatch {
        /// What was being checked, e.g. `"HoiSequence data"` or a file path.
        what: String,
        /// The expected shape, in words or numbers.
        expected: String,
        /// The shape that was given.
        got: String,
    },

    /// A value was NaN or infinite.
    #[error("{what}: non-finite value {value} at index {index}")]
    NonFinite {
        /// What was being checked.
        what: String,
        /// The flat index of the first offending value.
        index: usize,
        /// The offending value.
        value: f64,
    },

    /// A frame index was outside the sequence.
    #[error("frame {frame} is out of range for a sequence of {frames} frames")]
    FrameOutOfRange {
        /// The requested frame.
        frame: usize,
        /// The number of frames in the sequence.
        frames: usize,
    },

    /// A layout name was not one of the known layouts.
    #[error("unknown frame layout `{name}`; known layouts: {known}")]
    UnknownLayout {
        /// The name that was asked for.
        name: String,
        /// The known names, comma separated.
        known: String,
    },

    /// An operation needs a field that the sequence's layout does not have.
    #[error("layout `{layout}` has no field `{field}`, which {operation} needs")]
    MissingField {
        /// The layout's name.
        layout: &'static str,
        /// The missing field.
        field: &'static str,
        /// The operation that needed it.
        operation: &'static str,
    },

    /// A statistic made the transform undefined (a zero or negative standard deviation).
    #[error("{what}: invalid value {value} at feature {index} ({why})")]
    InvalidStatistic {
        /// Which statistic.
        what: String,
        /// The feature index.
        index: usize,
        /// The value.
        value: f64,
        /// Why it is invalid.
        why: &'static str,
    },

    /// A mesh is not usable for the requested query.
    #[error(
        "mesh is not watertight: {boundary_edges} boundary edges and {non_manifold_edges} \
             non-manifold edges; signed distances need a closed, consistently oriented mesh \
             (close it, or ask for `SignMode::Unsigned`)"
    )]
    NotWatertight {
        /// Edges used by exactly one triangle.
        boundary_edges: usize,
        /// Edges used by more than two triangles, or twice with the same orientation.
        non_manifold_edges: usize,
    },

    /// A mesh had no triangles, or an index pointed past the vertex list.
    #[error("invalid mesh: {reason}")]
    InvalidMesh {
        /// What is wrong with it.
        reason: String,
    },

    /// A `.npy` / `.npz` file could not be read or has an unsupported content.
    #[error("{path}: {reason}")]
    Npy {
        /// The file.
        path: PathBuf,
        /// What went wrong, in words.
        reason: String,
    },

    /// An array is missing from an `.npz` archive.
    #[error("{path}: no array named `{name}` (archive has: {available})")]
    MissingArray {
        /// The archive.
        path: PathBuf,
        /// The array that was asked for.
        name: String,
        /// The arrays the archive has, comma separated.
        available: String,
    },

    /// An I/O error while reading or writing a file.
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

impl Error {
    pub(crate) fn shape(
        what: impl Into<String>,
        expected: impl ToString,
        got: impl ToString,
    ) -> Self {
        Error::ShapeMismatch {
            what: what.into(),
            expected: expected.to_string(),
            got: got.to_string(),
        }
    }

    pub(crate) fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Error::Io {
            path: path.into(),
            source,
        }
    }

    pub(crate) fn npy(path: impl Into<PathBuf>, reason: impl Into<String>) -> Self {
        Error::Npy {
            path: path.into(),
            reason: reason.into(),
        }
    }
}

/// Returns an error naming the first non-finite value of `values`.
pub(crate) fn check_finite<T: Copy + Into<f64>>(what: &str, values: &[T]) -> Result<()> {
    match values.iter().position(|v| !(*v).into().is_finite()) {
        None => Ok(()),
        Some(index) => Err(Error::NonFinite {
            what: what.to_string(),
            index,
            value: values[index].into(),
        }),
    }
}
