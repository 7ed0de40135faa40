//! The one error type of the schema crate.

/// Result alias for the schema crate.
pub type Result<T, E = SchemaError> = std::result::Result<T, E>;

/// Invalid values for the shared types (classes, formula parameters).
#[derive(Debug, thiserror::Error)]
pub enum SchemaError {
    /// A road-user class name that is not one of the four.
    #[error("unknown class {0:?} (expected pedestrian, cyclist, vehicle or heavy_vehicle)")]
    UnknownClass(String),

    /// A risk-level name that is not one of the pyramid's four.
    #[error("unknown risk level {0:?} (expected none, moderate, high or fatal_injury)")]
    UnknownRiskLevel(String),

    /// A formula parameter key that does not exist.
    #[error("unknown formula parameter {key:?}; known: {known}")]
    UnknownParameter { key: String, known: String },

    /// A job file that is not a valid one.
    #[error("{0}")]
    JobFile(String),

    /// A formula parameter value that does not parse or is out of range.
    #[error("formula parameter {key}: {reason}")]
    BadParameter { key: String, reason: String },
}
