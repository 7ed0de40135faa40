//! Numbered, append-only migrations from the workspace's `migrations/` folder,
//! tracked by `PRAGMA user_version`. PRAGMAs that configure a connection (WAL,
//! foreign keys) are set per connection in `Store::open`, never in a migration.

use rusqlite::Connection;

/// `(version, file name, SQL)`; version N is the N-th entry. Append only.
pub const MIGRATIONS: &[(u32, &str, &str)] = &[
    (
        1,
        "0001_event_log.sql",
        include_str!("../../migrations/0001_event_log.sql"),
    ),
    (
        2,
        "0002_video_runs.sql",
        include_str!("../../migrations/0002_video_runs.sql"),
    ),
    (
        3,
        "0003_fusion.sql",
        include_str!("../../migrations/0003_fusion.sql"),
    ),
    (
        4,
        "0004_publication.sql",
        include_str!("../../migrations/0004_publication.sql"),
    ),
    (
        5,
        "0005_track_points_by_frame.sql",
        include_str!("../../migrations/0005_track_points_by_frame.sql"),
    ),
    (
        6,
        "0006_reprojections.sql",
        include_str!("../../migrations/0006_reprojections.sql"),
    ),
    (
        7,
        "0007_live_streams.sql",
        include_str!("../../migrations/0007_live_streams.sql"),
    ),
];

/// The schema version a store has after all migrations.
pub fn latest_version() -> u32 {
    MIGRATIONS.last().map(|m| m.0).unwrap_or(0)
}

/// Applies every migration newer than the database's `user_version`, each in its own
/// transaction together with the version bump. Returns the versions applied.
pub(crate) fn apply(conn: &mut Connection) -> Result<Vec<u32>, MigrationError> {
    let current: u32 = conn.query_row("PRAGMA user_version", [], |r| r.get(0))?;
    if current > latest_version() {
        return Err(MigrationError::Newer {
            found: current,
            known: latest_version(),
        });
    }
    let mut applied = Vec::new();
    for &(version, _name, sql) in MIGRATIONS.iter().filter(|m| m.0 > current) {
        // The version is read again under the write lock: of two processes opening
        // one new store at once, the second finds the first one's migrations done.
        let tx = conn.transaction_with_behavior(rusqlite::TransactionBehavior::Immediate)?;
        let now: u32 = tx.query_row("PRAGMA user_version", [], |r| r.get(0))?;
        if now >= version {
            continue;
        }
        tx.execute_batch(sql)?;
        tx.pragma_update(None, "user_version", version)?;
        tx.commit()?;
        applied.push(version);
    }
    Ok(applied)
}

#[derive(Debug)]
pub(crate) enum MigrationError {
    Sqlite(rusqlite::Error),
    Newer { found: u32, known: u32 },
}

impl From<rusqlite::Error> for MigrationError {
    fn from(e: rusqlite::Error) -> Self {
        MigrationError::Sqlite(e)
    }
}
