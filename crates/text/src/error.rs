//! The error type of `flowhoi-text`.

use std::path::PathBuf;

/// Everything that can go wrong in this crate.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// A `config.json` that does not describe a T5 encoder this crate can run.
    #[error("{path}: invalid T5 config: {reason}")]
    Config {
        /// The file (or `<memory>`).
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// A `tokenizer.json` that cannot be loaded or used.
    #[error("{path}: tokenizer: {reason}")]
    Tokenizer {
        /// The file (or `<memory>`).
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// Weights that do not match the model (missing, unexpected or mis-shaped keys), or a
    /// checkpoint that cannot be parsed.
    #[error(transparent)]
    Weights(#[from] flowhoi_kernels::Error),
    /// A feature-cache file that cannot be read or written.
    #[error("{path}: feature cache: {reason}")]
    Cache {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// A prompt that a feature cache does not hold.
    #[error("prompt {prompt:?} is not in the feature cache ({cached} prompts cached)")]
    UnknownPrompt {
        /// The prompt.
        prompt: String,
        /// How many prompts the cache holds.
        cached: usize,
    },
    /// An input the encoder cannot take (a token id outside the vocabulary, a mask that is
    /// not 0/1, ragged lengths, NaN features, an empty batch).
    #[error("{what}: {reason}")]
    InvalidInput {
        /// The input.
        what: &'static str,
        /// What is wrong with it.
        reason: String,
    },
}

/// The result type of this crate.
pub type Result<T> = std::result::Result<T, Error>;
