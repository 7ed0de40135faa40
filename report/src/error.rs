//! The one error type of the report crate.

use std::path::PathBuf;

/// Result alias for the report crate.
pub type Result<T, E = ReportError> = std::result::Result<T, E>;

/// Everything that can go wrong making a report. Errors about files name the file.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    /// Opening the session or running one of the report's queries failed.
    #[error(transparent)]
    Query(#[from] crosswatch_query::QueryError),

    /// A camera file or homography that cannot be used.
    #[error(transparent)]
    Geometry(#[from] crosswatch_geometry::GeometryError),

    /// Reading a query result failed.
    #[error("arrow")]
    Arrow(#[from] arrow::error::ArrowError),

    /// Reading or writing a file failed.
    #[error("{path}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },

    /// An image or video file that cannot be read or written as a picture.
    #[error("{path}: {reason}")]
    Image { path: PathBuf, reason: String },

    /// OpenCV failed while drawing (not while reading a file: that is `Image`).
    #[error("OpenCV")]
    OpenCv(#[from] opencv::Error),

    /// The session has no derived views yet.
    #[error("nothing has been derived yet; run `crosswatch derive` first")]
    NotDerived,

    /// The site has nothing to show (no positions, no occupancy cells …).
    #[error("site {site:?}: {what}")]
    NoData { site: String, what: String },

    /// A request the report cannot honour (bad option, degenerate homography …).
    #[error("{name}: {problem}")]
    Invalid { name: String, problem: String },

    /// A bug in crosswatch.
    #[error("internal error (a bug in crosswatch): {0}")]
    Internal(String),
}

impl ReportError {
    pub(crate) fn invalid(name: impl Into<String>, problem: impl Into<String>) -> Self {
        ReportError::Invalid {
            name: name.into(),
            problem: problem.into(),
        }
    }

    pub(crate) fn image(path: impl Into<PathBuf>, reason: impl Into<String>) -> Self {
        ReportError::Image {
            path: path.into(),
            reason: reason.into(),
        }
    }
}
