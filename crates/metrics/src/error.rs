//! The error type of `flowhoi-metrics`.

/// Everything that can go wrong in this crate.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// Inputs whose lengths must agree did not.
    #[error("{what}: expected {expected}, got {got}")]
    LengthMismatch {
        /// What was compared.
        what: String,
        /// The expected length.
        expected: usize,
        /// The given length.
        got: usize,
    },
    /// A value was NaN or infinite.
    #[error("{what}: non-finite value at index {index}")]
    NonFinite {
        /// Which input.
        what: String,
        /// The flat index.
        index: usize,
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
    /// A geometric query failed (an empty or open mesh where a closed one is needed).
    #[error(transparent)]
    Geometry(#[from] flowhoi_hoi_repr::Error),
}

/// The result type of this crate.
pub type Result<T> = std::result::Result<T, Error>;
