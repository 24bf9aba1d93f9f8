//! The crate's error type.

use std::path::PathBuf;

/// Everything that can go wrong in `flowhoi-retarget`.
///
/// Each variant names the offending item (link, joint, frame, field) so that the message says
/// what is wrong and where.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// The URDF text could not be parsed.
    #[error("URDF {origin}: cannot parse: {message}")]
    UrdfParse {
        /// The file, or `<string>` for in-memory text.
        origin: String,
        /// The parser's message.
        message: String,
    },
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// Two links share a name.
    #[error("URDF: link `{name}` is declared twice")]
    DuplicateLink {
        /// The repeated name.
        name: String,
    },
    /// Two joints share a name.
    #[error("URDF: joint `{name}` is declared twice")]
    DuplicateJoint {
        /// The repeated name.
        name: String,
    },
    /// A joint refers to a link that is not declared.
    #[error("URDF: joint `{joint}` refers to missing link `{link}`")]
    MissingLink {
        /// The joint.
        joint: String,
        /// The undeclared link.
        link: String,
    },
    /// A link is the child of two joints, so the links do not form a tree.
    #[error("URDF: link `{link}` is the child of both `{first}` and `{second}`")]
    MultipleParents {
        /// The link.
        link: String,
        /// One parent joint.
        first: String,
        /// The other parent joint.
        second: String,
    },
    /// Every link has a parent joint: the joints form a cycle.
    #[error("URDF: no root link (every link is some joint's child; the joints form a cycle)")]
    NoRoot,
    /// More than one link has no parent joint.
    #[error("URDF: several root links {roots:?}; a kinematic tree has exactly one")]
    MultipleRoots {
        /// The parentless links.
        roots: Vec<String>,
    },
    /// A link cannot be reached from the root: it lies on a cycle of joints.
    #[error("URDF: link `{link}` is not reachable from the root; its joints form a cycle")]
    Cycle {
        /// A link on the cycle.
        link: String,
    },
    /// A joint type the solvers do not support (floating, planar, spherical).
    #[error("URDF: joint `{joint}` has unsupported type {kind}")]
    UnsupportedJoint {
        /// The joint.
        joint: String,
        /// Its type.
        kind: String,
    },
    /// A joint's axis is zero or not finite, or a limit is NaN or inverted.
    #[error("URDF: joint `{joint}`: {reason}")]
    InvalidJoint {
        /// The joint.
        joint: String,
        /// What is wrong.
        reason: String,
    },
    /// A link's collision geometry or inertial is not a valid size, mass or pose.
    #[error("URDF: link `{link}`: {reason}")]
    InvalidLink {
        /// The link.
        link: String,
        /// What is wrong.
        reason: String,
    },
    /// A link name that the robot does not have.
    #[error("robot `{robot}` has no link `{name}` (links: {available})")]
    UnknownLink {
        /// The requested name.
        name: String,
        /// The robot.
        robot: String,
        /// The links it has, comma-separated.
        available: String,
    },
    /// A joint name that the robot does not have (or that is not movable).
    #[error("robot `{robot}` has no movable joint `{name}` (movable joints: {available})")]
    UnknownJoint {
        /// The requested name.
        name: String,
        /// The robot.
        robot: String,
        /// The movable joints it has, comma-separated.
        available: String,
    },
    /// A mesh reference could not be resolved to a file.
    #[error("link `{link}`: mesh `{filename}` cannot be resolved: {reason}")]
    UnresolvedMesh {
        /// The link.
        link: String,
        /// The filename as written in the URDF.
        filename: String,
        /// Why.
        reason: String,
    },
    /// An input array has the wrong size.
    #[error("{what}: expected {expected}, got {got}")]
    ShapeMismatch {
        /// Which input.
        what: String,
        /// The expected size or shape.
        expected: String,
        /// The size or shape given.
        got: String,
    },
    /// An input holds NaN or infinity.
    #[error("{what}: non-finite value at frame {frame}, element {index}")]
    NonFinite {
        /// Which input.
        what: String,
        /// The frame.
        frame: usize,
        /// The element within the frame.
        index: usize,
    },
    /// A configuration field is out of its valid range.
    #[error("config field `{field}`: {reason}")]
    InvalidConfig {
        /// The field.
        field: &'static str,
        /// What is wrong.
        reason: String,
    },
    /// An input trajectory has no frames.
    #[error("{what}: the trajectory has no frames")]
    EmptyTrajectory {
        /// Which input.
        what: String,
    },
    /// A frame's keypoints are degenerate: the wrist and knuckles do not span a hand frame.
    #[error("{what}: frame {frame}: the wrist and knuckle keypoints are coincident or collinear")]
    DegenerateKeypoints {
        /// Which input.
        what: String,
        /// The frame.
        frame: usize,
    },
    /// Writing an array file failed.
    #[error("writing {path}")]
    Npy {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: flowhoi_hoi_repr::Error,
    },
    /// Writing JSON failed.
    #[error("writing JSON {path}: {message}")]
    Json {
        /// The file.
        path: PathBuf,
        /// The serialiser's message.
        message: String,
    },
}

/// `Result` with this crate's [`Error`].
pub type Result<T> = std::result::Result<T, Error>;
