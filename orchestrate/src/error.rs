//! The crate's one error type.

use std::fmt::Display;
use std::path::PathBuf;

/// Result alias for this crate.
pub type Result<T, E = OrchestrateError> = std::result::Result<T, E>;

/// Everything a job can fail with. Errors of the crates it composes keep their own
/// message (and source chain); [`OrchestrateError::Context`] adds what the job was
/// doing, as the outermost line of the chain.
#[derive(Debug, thiserror::Error)]
pub enum OrchestrateError {
    /// Bad input: the message names the file or flag and the problem.
    #[error("{0}")]
    Invalid(String),
    /// What the job was doing when `source` failed.
    #[error("{context}")]
    Context {
        context: String,
        #[source]
        source: Box<OrchestrateError>,
    },
    #[error("{}: {what}: {source}", path.display())]
    Io {
        path: PathBuf,
        what: &'static str,
        #[source]
        source: std::io::Error,
    },
    #[error(transparent)]
    Schema(#[from] crosswatch_schema::SchemaError),
    #[error(transparent)]
    Store(#[from] crosswatch_store::StoreError),
    #[error(transparent)]
    Ingest(#[from] crosswatch_ingest::IngestError),
    #[error(transparent)]
    Query(#[from] crosswatch_query::QueryError),
    #[error(transparent)]
    Geometry(#[from] crosswatch_geometry::GeometryError),
    #[error(transparent)]
    Fusion(#[from] crosswatch_fusion::FusionError),
    #[error(transparent)]
    Eval(#[from] crosswatch_eval::EvalError),
    /// A bug in this crate (an invariant that should hold does not).
    #[error("internal error (a bug in crosswatch-orchestrate): {0}")]
    Internal(String),
}

impl OrchestrateError {
    /// This error with `context` as its outermost line.
    pub fn context(self, context: impl Display) -> OrchestrateError {
        OrchestrateError::Context {
            context: context.to_string(),
            source: Box::new(self),
        }
    }
}

/// `Err(OrchestrateError::Invalid(..))` from a message.
pub(crate) fn invalid<T>(message: impl Into<String>) -> Result<T> {
    Err(OrchestrateError::Invalid(message.into()))
}

/// Adds what the job was doing to an error, as `anyhow::Context` does.
pub trait Context<T> {
    fn context(self, context: impl Display) -> Result<T>;
    fn with_context<C: Display>(self, context: impl FnOnce() -> C) -> Result<T>;
}

impl<T, E: Into<OrchestrateError>> Context<T> for std::result::Result<T, E> {
    fn context(self, context: impl Display) -> Result<T> {
        self.map_err(|e| e.into().context(context))
    }

    fn with_context<C: Display>(self, context: impl FnOnce() -> C) -> Result<T> {
        self.map_err(|e| e.into().context(context()))
    }
}

impl<T> Context<T> for Option<T> {
    fn context(self, context: impl Display) -> Result<T> {
        self.ok_or_else(|| OrchestrateError::Invalid(context.to_string()))
    }

    fn with_context<C: Display>(self, context: impl FnOnce() -> C) -> Result<T> {
        self.ok_or_else(|| OrchestrateError::Invalid(context().to_string()))
    }
}
