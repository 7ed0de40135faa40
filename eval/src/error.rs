//! The crate's single error type.

use std::path::PathBuf;

/// Everything that can go wrong in this crate. Every variant that concerns a
/// file names the file, and every variant that concerns a line names the
/// (1-based) line number.
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    /// The file could not be opened for reading.
    #[error("cannot open {}: {source}", path.display())]
    Open {
        /// The file.
        path: PathBuf,
        /// The underlying I/O error.
        #[source]
        source: std::io::Error,
    },
    /// Reading a line failed (an I/O error, or the line is not valid UTF-8).
    #[error("{}:{line}: cannot read line: {source}", path.display())]
    Read {
        /// The file.
        path: PathBuf,
        /// 1-based line number.
        line: usize,
        /// The underlying I/O error.
        #[source]
        source: std::io::Error,
    },
    /// A line of a MOTChallenge file is malformed.
    #[error("{}:{line}: {reason}", path.display())]
    Parse {
        /// The file.
        path: PathBuf,
        /// 1-based line number.
        line: usize,
        /// What is wrong with the line.
        reason: String,
    },
    /// A box handed to [`crate::write_mot`] cannot be written because
    /// [`crate::read_mot`] would reject it (NaN, infinite or negative size).
    #[error("{}:{line}: refusing to write invalid box: {reason}", path.display())]
    InvalidBox {
        /// The file being written.
        path: PathBuf,
        /// 1-based line the box would have been written to (its index + 1).
        line: usize,
        /// What is wrong with the box.
        reason: String,
    },
    /// Creating or writing the file failed.
    #[error("cannot write {}: {source}", path.display())]
    Write {
        /// The file.
        path: PathBuf,
        /// The underlying I/O error.
        #[source]
        source: std::io::Error,
    },
    /// A Wildtrack camera could not be loaded or could not map a point.
    #[error("camera {camera_id}: {what}: {source}")]
    Geometry {
        /// The camera.
        camera_id: String,
        /// What was being done.
        what: String,
        /// The underlying geometry error.
        #[source]
        source: Box<crosswatch_geometry::GeometryError>,
    },
    /// Fusing an evaluation frame failed.
    #[error("{what}: {source}")]
    Fusion {
        /// The frame.
        what: String,
        /// The underlying fusion error.
        #[source]
        source: Box<crosswatch_fusion::FusionError>,
    },
    /// A file (or folder) could not be read.
    #[error("{}: cannot read: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying I/O error.
        #[source]
        source: std::io::Error,
    },
    /// A file was read but its content is invalid.
    #[error("{}: {problem}", path.display())]
    InvalidFile {
        /// The file.
        path: PathBuf,
        /// What is wrong with it.
        problem: String,
    },
    /// An evaluation input too dense to solve: so many entries of one frame can match
    /// one another that the assignment would need more memory than a tracking output
    /// ever asks for.
    #[error("{what}: {detail}; not a tracking output this evaluation can solve")]
    TooDense {
        /// The frame (or the identity assignment).
        what: String,
        /// How dense it is, and the limit.
        detail: String,
    },
    /// An evaluation input that cannot be evaluated.
    #[error("{what}: {problem}")]
    InvalidInput {
        /// The input.
        what: String,
        /// What is wrong with it.
        problem: String,
    },
    /// A bug in this crate (an invariant that should hold does not).
    #[error("internal error (a bug in crosswatch-eval): {0}")]
    Internal(String),
}

/// `Result` with [`EvalError`] as the error type.
pub type Result<T, E = EvalError> = std::result::Result<T, E>;
