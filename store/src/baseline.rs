//! The baseline the log's append rate is measured against (`crosswatch-bench derive`):
//! the same rows through a bare SQLite insert loop on a scratch file, one transaction,
//! one prepared statement, WAL and `synchronous = FULL` as the log uses. It lives here
//! because this crate alone speaks SQLite; it never touches a store.

use std::path::Path;
use std::time::{Duration, Instant};

use crate::error::{Result, StoreError};

/// Inserts `rows` (object id, t s, x m, y m) into a new table of the scratch database
/// `path` and returns the time the inserts and the commit took.
pub fn raw_sqlite_insert_loop(
    path: &Path,
    rows: impl Iterator<Item = (i64, f64, f64, f64)>,
) -> Result<Duration> {
    let sql = |source| StoreError::Sqlite {
        path: path.to_owned(),
        source,
    };
    let mut conn = rusqlite::Connection::open(path).map_err(sql)?;
    let _: String = conn
        .query_row("PRAGMA journal_mode = WAL", [], |r| r.get(0))
        .map_err(sql)?;
    conn.execute_batch(
        "PRAGMA synchronous = FULL; \
         CREATE TABLE points (point_id INTEGER PRIMARY KEY, object_id INTEGER, t_s REAL, x_m REAL, y_m REAL);",
    )
    .map_err(sql)?;
    let t = Instant::now();
    let tx = conn.transaction().map_err(sql)?;
    {
        let mut stmt = tx
            .prepare("INSERT INTO points (object_id, t_s, x_m, y_m) VALUES (?1, ?2, ?3, ?4)")
            .map_err(sql)?;
        for (object_id, t_s, x_m, y_m) in rows {
            stmt.execute(rusqlite::params![object_id, t_s, x_m, y_m])
                .map_err(sql)?;
        }
    }
    tx.commit().map_err(sql)?;
    Ok(t.elapsed())
}
