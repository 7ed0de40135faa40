//! The one error type of the query crate.

use std::path::PathBuf;

/// Result alias for the query crate.
pub type Result<T, E = QueryError> = std::result::Result<T, E>;

#[derive(Debug, thiserror::Error)]
pub enum QueryError {
    /// A query failed to plan or run (SQL errors land here).
    #[error("query failed")]
    DataFusion(#[from] datafusion::error::DataFusionError),

    #[error(transparent)]
    Store(#[from] crosswatch_store::StoreError),

    #[error("{path}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },

    #[error("arrow")]
    Arrow(#[from] arrow::error::ArrowError),

    /// A request that cannot be answered (unknown formula version, nothing derived yet).
    #[error("{0}")]
    Request(String),

    /// A bug in crosswatch.
    #[error("internal error (a bug in crosswatch): {0}")]
    Internal(String),
}
