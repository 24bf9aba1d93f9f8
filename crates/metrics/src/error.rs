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
    /// A mesh that must be closed is not.
    #[error(
        "the {what} mesh is not watertight ({boundary_edges} boundary edges, \
         {non_manifold_edges} non-manifold edges); this metric needs a closed, consistently \
         oriented surface"
    )]
    NotClosed {
        /// Which mesh ("hand", "object").
        what: &'static str,
        /// Edges used by exactly one triangle.
        boundary_edges: usize,
        /// Edges used by more than two triangles, or twice in the same direction.
        non_manifold_edges: usize,
    },
    /// An error in one sequence of a set.
    #[error("sequence {name:?}: {source}")]
    InSequence {
        /// The sequence's name.
        name: String,
        /// What went wrong.
        source: Box<Error>,
    },
    /// A geometric query failed (an empty or open mesh where a closed one is needed), or a
    /// file could not be written (the error names it).
    #[error(transparent)]
    Geometry(#[from] flowhoi_hoi_repr::Error),
    /// An action classifier could not label a sequence.
    #[error("action classifier: {reason}")]
    Classifier {
        /// Why.
        reason: String,
    },
    /// A report file that cannot be read back, or reports that cannot be merged.
    #[error("report {what}: {reason}")]
    Report {
        /// The file, or which reports.
        what: String,
        /// What is wrong.
        reason: String,
    },
    /// An action classifier file (`flowhoi classifier`'s JSON) cannot be read or written.
    #[error("classifier {path}: {reason}")]
    ClassifierFile {
        /// The file.
        path: std::path::PathBuf,
        /// What is wrong.
        reason: String,
    },
}

impl Error {
    pub(crate) fn not_closed(
        what: &'static str,
        mesh: &flowhoi_hoi_repr::mesh::ObjectMesh,
    ) -> Self {
        let d = mesh.edge_defects();
        Error::NotClosed {
            what,
            boundary_edges: d.boundary,
            non_manifold_edges: d.non_manifold,
        }
    }
}

/// The result type of this crate.
pub type Result<T> = std::result::Result<T, Error>;
