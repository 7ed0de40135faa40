//! The one error type of the geometry crate.

use std::path::PathBuf;

/// Result alias for the geometry crate.
pub type Result<T, E = GeometryError> = std::result::Result<T, E>;

/// Everything that can go wrong building, estimating, reading or applying a camera model.
///
/// File-related variants always name the file and the problem (and the field, where there is
/// one), so a message is enough to fix the input without a debugger.
#[derive(Debug, thiserror::Error)]
pub enum GeometryError {
    /// A site file is not valid TOML of the expected shape.
    #[error("{path}: not a valid site file: {reason}")]
    SiteParse { path: String, reason: String },

    /// A zone of a site file is invalid (names the zone).
    #[error("{path}: zone {zone:?}: {reason}")]
    SiteZone {
        path: String,
        zone: String,
        reason: String,
    },

    /// A site file is invalid elsewhere (its name, a count line).
    #[error("{path}: {reason}")]
    Site { path: String, reason: String },

    /// A file could not be read at all (missing, permissions).
    #[error("{path}: cannot read: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },

    /// A file was read but its content is invalid: bad syntax, a missing or malformed field,
    /// a value out of range, or a referenced file that disagrees with it.
    #[error("{path}: {problem}")]
    InvalidFile { path: PathBuf, problem: String },

    /// A parameter passed through the API is out of its domain (names the parameter).
    #[error("invalid {name}: {problem}")]
    InvalidParameter { name: String, problem: String },

    /// An input value is NaN or infinite.
    #[error("non-finite value in {0}")]
    NonFinite(String),

    /// Estimation needs more correspondences than were given.
    #[error("too few correspondences: {got}, at least {need} are needed")]
    TooFewPoints { got: usize, need: usize },

    /// Two inputs that must have the same length do not.
    #[error("{what}: {left} vs {right} elements")]
    LengthMismatch {
        what: String,
        left: usize,
        right: usize,
    },

    /// The configuration cannot determine a unique solution (collinear points, a pixel at
    /// the epipole, a point at infinity, …).
    #[error("degenerate configuration: {0}")]
    Degenerate(String),

    /// A matrix that must be invertible is (numerically) singular.
    #[error("matrix is not invertible: {0}")]
    NotInvertible(String),

    /// The viewing ray of a pixel meets the ground plane behind the camera (the pixel is
    /// above the horizon), or a world point lies behind the camera.
    #[error("{0} maps behind the camera")]
    BehindCamera(String),

    /// The viewing ray of a pixel is parallel to the ground plane (the pixel is on the
    /// horizon).
    #[error("the ray through {0} is parallel to the ground plane")]
    ParallelToGround(String),

    /// An iterative solver (undistortion) did not converge; the pixel is probably far
    /// outside the region where the distortion model is valid.
    #[error("{0} did not converge")]
    NoConvergence(String),

    /// A bug in crosswatch-geometry, not in the input.
    #[error("internal error (a bug in crosswatch-geometry): {0}")]
    Internal(String),
}

impl GeometryError {
    /// An [`GeometryError::InvalidFile`] for `path`.
    pub(crate) fn file(path: impl Into<PathBuf>, problem: impl Into<String>) -> Self {
        GeometryError::InvalidFile {
            path: path.into(),
            problem: problem.into(),
        }
    }

    /// Attaches a file name to an error raised while validating that file's content: an
    /// API-level error becomes an [`GeometryError::InvalidFile`] naming `path` and `context`.
    pub(crate) fn in_file(self, path: &std::path::Path, context: &str) -> Self {
        match self {
            e @ (GeometryError::Io { .. } | GeometryError::InvalidFile { .. }) => e,
            GeometryError::Internal(m) => GeometryError::Internal(m),
            other => GeometryError::file(path, format!("{context}: {other}")),
        }
    }
}

/// Returns `NonFinite(what)` unless every value is finite.
pub(crate) fn ensure_finite(what: &str, values: &[f64]) -> Result<()> {
    if values.iter().all(|v| v.is_finite()) {
        Ok(())
    } else {
        Err(GeometryError::NonFinite(what.to_string()))
    }
}

/// Formats a pixel for messages.
pub(crate) fn fmt_px(pixel_px: [f64; 2]) -> String {
    format!("pixel ({:.3}, {:.3})", pixel_px[0], pixel_px[1])
}
