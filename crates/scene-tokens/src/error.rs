//! The error type of `flowhoi-scene-tokens`.

/// Everything that can go wrong in this crate.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// A buffer had the wrong length.
    #[error("{what}: expected {expected}, got {got}")]
    ShapeMismatch {
        /// What was being checked.
        what: &'static str,
        /// The expected length, in words.
        expected: &'static str,
        /// The given length.
        got: usize,
    },
    /// A parameter outside its domain.
    #[error("{what} = {value} is outside {domain}")]
    OutOfDomain {
        /// The parameter.
        what: &'static str,
        /// Its value.
        value: f64,
        /// The allowed range.
        domain: &'static str,
    },
    /// A scene input a model cannot use (see [`SceneInput::load`](crate::input::SceneInput::load)).
    #[error("{path}: {reason}")]
    SceneInput {
        /// The scene's path.
        path: String,
        /// What is wrong.
        reason: String,
    },
    /// A file of a scene input that could not be read.
    #[error("{path}: {source}")]
    SceneFile {
        /// The file.
        path: String,
        /// The reader's error.
        #[source]
        source: Box<Error>,
    },
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The I/O error.
        source: std::io::Error,
    },
    /// A malformed PLY header.
    #[error("PLY header, line {line}: {reason}")]
    PlyHeader {
        /// 1-based header line.
        line: usize,
        /// What is wrong.
        reason: String,
    },
    /// A PLY property that is missing or has the wrong type.
    #[error("PLY element `{element}`, property `{property}`: {reason}")]
    PlyProperty {
        /// The element.
        element: String,
        /// The property.
        property: String,
        /// What is wrong.
        reason: String,
    },
    /// Truncated or unparsable PLY data.
    #[error("PLY element `{element}`, row {row} ({location}): {reason}")]
    PlyData {
        /// The element.
        element: String,
        /// 0-based row.
        row: usize,
        /// `byte N` (binary) or `line N` (ASCII).
        location: String,
        /// What is wrong.
        reason: String,
    },
    /// A NaN or infinite value in a PLY file.
    #[error("PLY element `{element}`, row {row}: property `{property}` is not finite")]
    PlyNonFinite {
        /// The element.
        element: String,
        /// 0-based row.
        row: usize,
        /// The property.
        property: String,
    },
    /// Non-finite input points.
    #[error("{what}: non-finite value at point {index}")]
    NonFinite {
        /// Which input.
        what: &'static str,
        /// The point.
        index: usize,
    },
}

/// The result type of this crate.
pub type Result<T> = std::result::Result<T, Error>;
