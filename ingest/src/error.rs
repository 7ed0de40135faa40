//! The one error type of the ingest crate.

use std::path::PathBuf;

/// Result alias for the ingest crate.
pub type Result<T, E = IngestError> = std::result::Result<T, E>;

/// Everything that can go wrong turning an input (CSV, video, model) into events.
/// Every variant that concerns a file names it.
#[derive(Debug, thiserror::Error)]
pub enum IngestError {
    /// The file could not be opened or read.
    #[error("{path}: cannot read")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },

    /// A trajectory CSV row is malformed; nothing from the file is committed.
    #[error("{path}:{line}: {reason}")]
    BadRow {
        path: PathBuf,
        line: u64,
        reason: String,
    },

    /// The whole file is unusable (no header, wrong columns, empty).
    #[error("{path}: {reason}")]
    BadFile { path: PathBuf, reason: String },

    /// Video could not be opened or decoded.
    #[error("{path}: video: {reason}")]
    Video { path: PathBuf, reason: String },

    /// The detector model could not be loaded or run.
    #[error("{path}: model: {reason}")]
    Model { path: PathBuf, reason: String },

    /// The ONNX Runtime shared library could not be found or loaded.
    #[error("{path}: ONNX Runtime library: {reason}")]
    Runtime { path: PathBuf, reason: String },

    /// A frame handed to a detector is unusable (wrong pixel type, empty).
    #[error("invalid frame: {0}")]
    InvalidFrame(String),

    /// An OpenCV call failed outside the context of one file.
    #[error("opencv")]
    OpenCv(#[from] opencv::Error),

    /// A bug in crosswatch, not in the input.
    #[error("internal error (a bug in crosswatch): {0}")]
    Internal(String),
}
