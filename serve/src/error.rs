//! The dashboard's one error type; each becomes a JSON `{"error": …}` response with
//! the status that says whose fault it was.

use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};

pub type Result<T, E = ServeError> = std::result::Result<T, E>;

#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    /// A bad request: names the parameter and the problem.
    #[error("{0}")]
    Request(String),
    #[error("{0}")]
    NotFound(String),
    /// The server is doing this already (a derivation runs).
    #[error("{0}")]
    Busy(String),
    #[error("cannot listen on {addr}: {source}")]
    Bind {
        addr: String,
        source: std::io::Error,
    },
    #[error(transparent)]
    Store(#[from] crosswatch_store::StoreError),
    #[error(transparent)]
    Query(#[from] crosswatch_query::QueryError),
    #[error(transparent)]
    Report(#[from] crosswatch_report::ReportError),
    #[error("encoding the response: {0}")]
    Encode(String),
    #[error("{0}")]
    Internal(String),
}

impl From<arrow::error::ArrowError> for ServeError {
    fn from(e: arrow::error::ArrowError) -> Self {
        ServeError::Encode(e.to_string())
    }
}

impl IntoResponse for ServeError {
    fn into_response(self) -> Response {
        let status = match &self {
            ServeError::Request(_) => StatusCode::BAD_REQUEST,
            ServeError::NotFound(_) => StatusCode::NOT_FOUND,
            ServeError::Busy(_) => StatusCode::CONFLICT,
            ServeError::Report(crosswatch_report::ReportError::NotDerived) => StatusCode::NOT_FOUND,
            _ => StatusCode::INTERNAL_SERVER_ERROR,
        };
        (
            status,
            axum::Json(serde_json::json!({ "error": self.to_string() })),
        )
            .into_response()
    }
}

/// An error and its causes, one line.
pub(crate) fn error_chain(e: &dyn std::error::Error) -> String {
    let mut text = e.to_string();
    let mut source = e.source();
    while let Some(s) = source {
        let s_text = s.to_string();
        if !text.ends_with(&s_text) {
            text.push_str(": ");
            text.push_str(&s_text);
        }
        source = s.source();
    }
    text
}
