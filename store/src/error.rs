//! The one error type of the store crate.

use std::path::PathBuf;

/// Result alias for the store crate.
pub type Result<T, E = StoreError> = std::result::Result<T, E>;

/// Everything that can go wrong reading or appending to a store. Each names its file.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    #[error("{path}")]
    Sqlite {
        path: PathBuf,
        #[source]
        source: rusqlite::Error,
    },

    /// Another process held the log's write lock for longer than the store waits.
    #[error(
        "{path}: busy: another process kept the log's write lock for longer than this one waits (--lock-wait-s); try again when it has finished"
    )]
    Busy { path: PathBuf },

    #[error("{path}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },

    #[error("{path}: parquet")]
    Parquet {
        path: PathBuf,
        #[source]
        source: parquet::errors::ParquetError,
    },

    /// The store is from a newer crosswatch, or its files disagree with its manifest.
    #[error("{path}: {reason}")]
    Corrupt { path: PathBuf, reason: String },

    /// A dataset URL that cannot be opened, or an object-store request that failed.
    #[error("{url}: {reason}")]
    Dataset { url: String, reason: String },

    /// A value the store refuses (bad site name, invalid formula set).
    #[error(transparent)]
    Invalid(#[from] crosswatch_schema::SchemaError),

    /// An incomplete run would be resumed by another build than the one that began it.
    #[error(
        "{path}: run {run_id} was begun by {began} and is incomplete; this is {now}. Resuming it would mix two pipelines in one run: finish it with the build that began it, or ingest into another store (--store) to start a new run"
    )]
    BuildChanged {
        path: PathBuf,
        run_id: i64,
        began: String,
        now: String,
    },

    /// A failpoint fired (test builds only; see `failpoint`).
    #[error("failpoint {failpoint} fired")]
    Injected { failpoint: &'static str },

    /// A bug in crosswatch, not in the input or the store.
    #[error("internal error (a bug in crosswatch): {0}")]
    Internal(String),
}
