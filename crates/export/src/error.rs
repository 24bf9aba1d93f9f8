//! The error type of `flowhoi-export`.

/// Everything that can go wrong here.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// An input that cannot be exported (what is wrong).
    #[error("export: {0}")]
    Input(String),
    /// A file could not be written (the path and the cause).
    #[error("export: {0}")]
    Io(String),
}

/// The result type of this crate.
pub type Result<T> = std::result::Result<T, Error>;
