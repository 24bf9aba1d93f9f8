//! The crate's error type.

/// Everything that can go wrong in `flowhoi-contact`. Each variant names the item.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// A configuration value is out of range or not finite.
    #[error("contact config: `{field}` = {value}: {reason}")]
    Config {
        /// The field, e.g. `weights.carry`.
        field: &'static str,
        /// Its value.
        value: f64,
        /// What it must be.
        reason: &'static str,
    },
    /// The object mesh has no inside, so penetration is undefined.
    #[error("contact objective: the object mesh {0}")]
    Mesh(String),
    /// The sequence cannot be refined as given.
    #[error("contact objective: {0}")]
    Sequence(String),
    /// A frame holds NaN or infinite values.
    #[error("contact objective: frame {frame}: {what} is not finite")]
    NonFinite {
        /// The frame.
        frame: usize,
        /// Which value.
        what: String,
    },
    /// The sequence refused a value.
    #[error("contact objective: {0}")]
    Repr(#[from] flowhoi_hoi_repr::Error),
    /// The hand model refused a value.
    #[error("contact objective: {0}")]
    Mano(#[from] flowhoi_mano::Error),
}

/// `Result` with this crate's [`Error`].
pub type Result<T> = std::result::Result<T, Error>;
