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

    /// A frame of a video has a size other than that of its first frame.
    #[error(
        "{path}: video: frame {frame} is {got_width_px}×{got_height_px} px, but the stream started at {width_px}×{height_px} px"
    )]
    FrameSizeChanged {
        path: PathBuf,
        frame: u64,
        width_px: u32,
        height_px: u32,
        got_width_px: u32,
        got_height_px: u32,
    },

    /// A live stream could not be opened, or delivered no frame (the URL is shown with any
    /// password hidden).
    #[error("{url}: stream: {reason}")]
    Stream { url: String, reason: String },

    /// The decoding thread of a video could not be started or died.
    #[error("{path}: video: decode thread: {reason}")]
    DecodeThread { path: PathBuf, reason: String },

    /// A pipeline, decode, refine or track parameter is out of its range.
    #[error("invalid parameter: {0}")]
    InvalidParams(String),

    /// An image could not be decoded, or does not fit the others (calibration).
    #[error("{path}: image: {reason}")]
    Image { path: PathBuf, reason: String },

    /// A camera calibration cannot be computed from its inputs (too few usable images,
    /// mismatched lists, a degenerate result).
    #[error("calibration: {0}")]
    Calibration(String),

    /// A bug in crosswatch, not in the input.
    #[error("internal error (a bug in crosswatch): {0}")]
    Internal(String),
}
