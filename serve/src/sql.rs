//! The SQL the endpoints share: a query's rows as JSON, text quoted as a SQL literal.

use arrow::array::RecordBatch;
use crosswatch_query::Session;
use serde_json::Value;

use crate::{Result, ServeError};

pub(crate) fn has_table(session: &Session, name: &str) -> bool {
    session.ctx.table_exist(name).unwrap_or(false)
}

pub(crate) async fn sql(session: &Session, q: &str) -> Result<Vec<RecordBatch>> {
    Ok(crosswatch_query::run_sql(&session.ctx, q).await?)
}

/// The rows of one query, as JSON objects.
pub(crate) async fn query_rows(session: &Session, q: &str) -> Result<Vec<Value>> {
    rows(&sql(session, q).await?)
}

/// Result rows as JSON objects (NULLs as null).
pub(crate) fn rows(batches: &[RecordBatch]) -> Result<Vec<Value>> {
    let mut buf = Vec::new();
    {
        let mut w = arrow::json::WriterBuilder::new()
            .with_explicit_nulls(true)
            .build::<_, arrow::json::writer::JsonArray>(&mut buf);
        for b in batches {
            w.write(b)?;
        }
        w.finish()?;
    }
    if buf.is_empty() {
        return Ok(Vec::new());
    }
    serde_json::from_slice(&buf).map_err(|e| ServeError::Encode(e.to_string()))
}

pub(crate) fn quote(s: &str) -> String {
    format!("'{}'", s.replace('\'', "''"))
}
