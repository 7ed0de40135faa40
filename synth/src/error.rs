//! The synthetic-scene error type.

use std::path::{Path, PathBuf};

/// What can go wrong while building or writing a scene.
#[derive(Debug, thiserror::Error)]
pub enum SynthError {
    /// No scene of that name.
    #[error("unknown scene {name:?} (known: {known})")]
    UnknownScene { name: String, known: String },
    /// A parameter out of range (duration, frame rate).
    #[error("{name}: {problem}")]
    InvalidParameter { name: String, problem: String },
    /// An input file (the crops' video or ground truth) is missing, unreadable or unusable.
    #[error("{path}: {problem}")]
    InvalidInput { path: PathBuf, problem: String },
    /// Writing an output file failed.
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    /// OpenCV failed (video writer, drawing).
    #[error("{path}: OpenCV: {source}")]
    OpenCv {
        path: PathBuf,
        source: opencv::Error,
    },
    /// A camera model could not be built.
    #[error("camera {camera}: {source}")]
    Geometry {
        camera: String,
        source: crosswatch_geometry::GeometryError,
    },
    /// A bug in this crate.
    #[error("internal error (a bug): {0}")]
    Internal(String),
}

/// Result with [`SynthError`].
pub type Result<T, E = SynthError> = std::result::Result<T, E>;

/// The error of an OpenCV call on the file `path` (a video read or written, a frame drawn).
pub(crate) fn opencv_error(path: &Path) -> impl Fn(opencv::Error) -> SynthError + '_ {
    move |source| SynthError::OpenCv {
        path: path.to_owned(),
        source,
    }
}
