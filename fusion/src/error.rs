//! The one error type of the fusion crate.

use std::path::PathBuf;

/// Result alias for the fusion crate.
pub type Result<T, E = FusionError> = std::result::Result<T, E>;

/// Everything that can go wrong fusing one frame of several cameras or evaluating a fusion.
///
/// Variants about one camera name it (`camera_id`), variants about a file name the file, so
/// that a message is enough to find the bad input.
#[derive(Debug, thiserror::Error)]
pub enum FusionError {
    /// A parameter is out of its domain (names the parameter).
    #[error("invalid fusion parameter {name}: {problem}")]
    InvalidParameter { name: String, problem: String },

    /// An observation, image or camera handed to [`crate::fuse_frame`] is invalid.
    #[error("{what}: {problem}")]
    InvalidInput { what: String, problem: String },

    /// A camera model could not map an observation (a decision point above the horizon,
    /// a pixel outside the valid region of the distortion model, …).
    #[error("camera {camera_id}: {what}: {source}")]
    Geometry {
        camera_id: String,
        what: String,
        #[source]
        source: crosswatch_geometry::GeometryError,
    },

    /// A file could not be read.
    #[error("{}: cannot read: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },

    /// A file was read but its content is invalid.
    #[error("{}: {problem}", path.display())]
    InvalidFile { path: PathBuf, problem: String },

    /// A bug in this crate (an invariant that should hold does not).
    #[error("internal error (a bug in crosswatch-fusion): {0}")]
    Internal(String),
}

impl FusionError {
    pub(crate) fn invalid_input(what: impl Into<String>, problem: impl Into<String>) -> Self {
        FusionError::InvalidInput {
            what: what.into(),
            problem: problem.into(),
        }
    }

    pub(crate) fn invalid_parameter(name: impl Into<String>, problem: impl Into<String>) -> Self {
        FusionError::InvalidParameter {
            name: name.into(),
            problem: problem.into(),
        }
    }
}
