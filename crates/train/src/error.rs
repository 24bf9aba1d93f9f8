use std::path::PathBuf;

/// Errors of training and of the action classifier.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// A configuration file or value is wrong.
    #[error("training config {path}: {reason}")]
    Config {
        /// The file (`<config>` for a value built in code).
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// The dataset cannot be used for this run.
    #[error("training data: {0}")]
    Data(#[from] flowhoi_data::Error),
    /// The data does not fit the run.
    #[error("training data {path}: {reason}")]
    Dataset {
        /// The dataset directory.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// A model error.
    #[error(transparent)]
    Flow(#[from] flowhoi_flow::Error),
    /// A representation error (statistics, normalisation).
    #[error(transparent)]
    Repr(#[from] flowhoi_hoi_repr::Error),
    /// A text encoder error.
    #[error(transparent)]
    Text(#[from] flowhoi_text::Error),
    /// The action classifier (a file that cannot be read or written).
    #[error(transparent)]
    Metrics(#[from] flowhoi_metrics::Error),
    /// A checkpoint or run directory cannot be read or written.
    #[error("checkpoint {path}: {reason}")]
    Checkpoint {
        /// The file or directory.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// The loss or a gradient stopped being finite.
    #[error("step {step}: {what} is not finite ({value})")]
    NonFinite {
        /// The step.
        step: usize,
        /// The quantity.
        what: String,
        /// Its value.
        value: f64,
    },
}

/// `Result` with this crate's [`Error`].
pub type Result<T> = std::result::Result<T, Error>;

pub(crate) fn ckpt_err(path: impl Into<PathBuf>, reason: impl std::fmt::Display) -> Error {
    Error::Checkpoint {
        path: path.into(),
        reason: reason.to_string(),
    }
}

impl From<flowhoi_flow::kernels::Error> for Error {
    /// A state-dict problem, as `flowhoi-flow` reports it.
    fn from(e: flowhoi_flow::kernels::Error) -> Self {
        Error::Flow(e.into())
    }
}
