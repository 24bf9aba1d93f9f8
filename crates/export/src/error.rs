//! The error type of `flowhoi-export`.

use std::path::PathBuf;

/// Everything that can go wrong here.
///
/// Each variant that wraps another error keeps it as its [`source`](std::error::Error::source),
/// and says it in its own message too (most callers print one line; the CLI drops the repeat
/// when it prints the chain).
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// An input that cannot be exported (what is wrong).
    #[error("export: {0}")]
    Input(String),
    /// A file could not be written, or an array of it could not be built (the cause names the
    /// file).
    #[error("export: {0}")]
    Write(#[from] flowhoi_hoi_repr::Error),
    /// A directory could not be created.
    #[error("export: cannot create {}: {source}", path.display())]
    Io {
        /// The directory.
        path: PathBuf,
        /// The cause.
        #[source]
        source: std::io::Error,
    },
    /// An image could not be encoded as PNG.
    #[error("export: encoding a PNG: {0}")]
    Png(#[source] png::EncodingError),
    /// The glTF JSON could not be encoded.
    #[error("export: encoding the glTF JSON: {0}")]
    Json(#[source] serde_json::Error),
}

/// The result type of this crate.
pub type Result<T> = std::result::Result<T, Error>;
