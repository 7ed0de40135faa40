//! The append-only event log. This is the only crate that opens SQL: SQLite (WAL)
//! holds the facts, sealed immutable Parquet segments are their analytic copy, and
//! two manifests (`segments`, `derivations`) say which Parquet files are durable.
//!
//! Invariants: facts are only ever inserted (triggers reject UPDATE and DELETE);
//! a run is identified by its content hash plus parameters, so appending the same
//! input twice adds nothing; a Parquet file is listed only after it is fsynced and
//! renamed into place.

mod baseline;
mod calibrations;
mod catalogue;
mod check;
pub mod dataset;
pub mod derived;
pub mod error;
pub mod failpoint;
mod fusion;
pub mod memory;
mod migrations;
pub mod parquet_file;
mod seal;
mod video_run;

use std::path::{Path, PathBuf};

use crosswatch_schema::{FormulaParams, ImportedTrack, NewRun, layout};
use rusqlite::{Connection, OptionalExtension, TransactionBehavior, params};

pub use baseline::raw_sqlite_insert_loop;
pub use calibrations::CalibrationRecord;
pub use catalogue::{CATALOGUE_TABLES, catalogue_schema};
pub use check::{CheckReport, Problem, RepairReport};
pub use dataset::{Dataset, DatasetManifest, ManifestFile};
pub use derived::{
    DerivedFile, DerivedPartition, derived_partitions, publish_derived_partition,
    read_derived_partition,
};
pub use error::{Result, StoreError};
pub use fusion::{FusedMember, FusedObject, FusionInput, LoggedWorldPoint};
pub use migrations::{MIGRATIONS, latest_version};
pub use parquet_file::{
    AtomicParquetWriter, Codec, EncodedRowGroup, FileInfo, FileOptions, RowGroupEncoder,
    RowGroupFile, write_file_durably,
};
pub use seal::SegmentRecord;
pub use video_run::{
    BatchCounts, DecodeHealthRecord, FrameSpan, LoggedTrackPoint, RunDigest, RunOutcome, RunState,
    StreamGap,
};

/// How long a write waits, by default, for another process's write transaction (a
/// batch, a seal's commit, a derivation's listing: each holds the lock for
/// milliseconds, so a longer wait means a stuck or very slow writer).
pub const DEFAULT_LOCK_WAIT: std::time::Duration = std::time::Duration::from_secs(60);

/// `PRAGMA journal_mode = WAL`, retried for up to `lock_wait` while the database is busy.
/// Switching a new database to WAL takes an exclusive lock, and SQLite gives up on it at
/// once, without the busy handler, when another process switches the same new file at that
/// moment (two processes creating one store: 3 of 40 such pairs failed before).
fn switch_to_wal(conn: &Connection, lock_wait: std::time::Duration) -> rusqlite::Result<String> {
    let started = std::time::Instant::now();
    loop {
        match conn.query_row("PRAGMA journal_mode = WAL", [], |r| r.get(0)) {
            Err(rusqlite::Error::SqliteFailure(e, _))
                if e.code == rusqlite::ErrorCode::DatabaseBusy && started.elapsed() < lock_wait =>
            {
                std::thread::sleep(std::time::Duration::from_millis(10));
            }
            other => return other,
        }
    }
}

/// SQL fragment for "now" in the log's timestamp format (RFC 3339, UTC, ms).
const NOW: &str = "strftime('%Y-%m-%dT%H:%M:%fZ', 'now')";

/// An open store: a folder with the SQLite log and its Parquet files.
pub struct Store {
    dir: PathBuf,
    log_path: PathBuf,
    conn: Connection,
    /// Where sealed segments go: the store's `segments/` folder unless set.
    dataset: dataset::Dataset,
    /// This log's identity among a shared dataset's writers (`store_identity`).
    store_id: String,
}

/// A run as recorded.
#[derive(Debug, Clone, PartialEq)]
pub struct RunRecord {
    pub run_id: i64,
    pub run_key: String,
    pub kind: String,
    pub site: String,
    pub source_path: String,
    pub content_sha256: String,
    pub params_json: String,
    pub software_version: String,
    pub created_at: String,
}

/// What appending an import did.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum AppendOutcome {
    /// A new run with this many objects and points.
    Added {
        run_id: i64,
        objects: u64,
        points: u64,
    },
    /// The same input with the same parameters was already in the log: nothing added.
    AlreadyPresent { run_id: i64 },
}

/// A materialised view file for one formula version, as listed in the manifest.
#[derive(Debug, Clone, PartialEq)]
pub struct DerivationRecord {
    pub formula_version: i64,
    pub view_name: String,
    /// The newest `segments.segment_id` the derivation read (0: none).
    pub input_watermark: i64,
    /// Relative to the store folder.
    pub path: String,
    pub rows: u64,
    pub bytes: u64,
    pub sha256: String,
    /// Positions the derivation read.
    pub input_rows: u64,
}

/// Maps a rusqlite error to one naming the log file; owns its path, so the store can
/// be borrowed mutably while it is alive.
pub(crate) fn sql_error(log_path: &Path) -> impl Fn(rusqlite::Error) -> StoreError + use<> {
    let path = log_path.to_owned();
    move |source| sqlite_error(&path, source)
}

/// A SQLite error naming the log; "busy" (another process kept the write lock past
/// the wait) becomes [`StoreError::Busy`], which says so in words.
pub(crate) fn sqlite_error(path: &Path, source: rusqlite::Error) -> StoreError {
    if source.sqlite_error_code() == Some(rusqlite::ErrorCode::DatabaseBusy) {
        return StoreError::Busy {
            path: path.to_owned(),
        };
    }
    StoreError::Sqlite {
        path: path.to_owned(),
        source,
    }
}

/// The run with this key, if any.
pub(crate) fn find_run(
    tx: &rusqlite::Transaction<'_>,
    run_key: &str,
) -> rusqlite::Result<Option<i64>> {
    tx.query_row(
        "SELECT run_id FROM runs WHERE run_key = ?1",
        [run_key],
        |r| r.get(0),
    )
    .optional()
}

/// Appends a run row; returns its id.
pub(crate) fn insert_run(
    tx: &rusqlite::Transaction<'_>,
    run: &NewRun,
    run_key: &str,
) -> rusqlite::Result<i64> {
    tx.execute(
        &format!(
            "INSERT INTO runs (run_key, kind, site, camera, source_path, content_sha256, \
             params_json, software_version, created_at) \
             VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, {NOW})"
        ),
        params![
            run_key,
            run.kind.as_str(),
            run.site,
            run.camera,
            run.source_path,
            run.content_sha256,
            run.params_json,
            run.software_version
        ],
    )?;
    Ok(tx.last_insert_rowid())
}

impl Store {
    /// Opens (creating if needed) the store in `dir` and applies pending migrations;
    /// writes wait up to [`DEFAULT_LOCK_WAIT`] for another process's.
    pub fn open(dir: &Path) -> Result<Store> {
        Self::open_waiting(dir, DEFAULT_LOCK_WAIT)
    }

    /// [`Store::open`], with writes waiting up to `lock_wait` for another process's.
    pub fn open_waiting(dir: &Path, lock_wait: std::time::Duration) -> Result<Store> {
        std::fs::create_dir_all(dir).map_err(|source| StoreError::Io {
            path: dir.to_owned(),
            source,
        })?;
        let log_path = dir.join(layout::LOG_FILE);
        let sql = |source| sqlite_error(&log_path, source);
        let mut conn = Connection::open(&log_path).map_err(&sql)?;
        conn.busy_timeout(lock_wait).map_err(&sql)?;
        let mode = switch_to_wal(&conn, lock_wait).map_err(&sql)?;
        if !mode.eq_ignore_ascii_case("wal") {
            return Err(StoreError::Corrupt {
                path: log_path,
                reason: format!("cannot switch to WAL journal mode (got {mode})"),
            });
        }
        conn.execute_batch("PRAGMA synchronous = FULL; PRAGMA foreign_keys = ON;")
            .map_err(&sql)?;
        migrations::apply(&mut conn).map_err(|e| match e {
            migrations::MigrationError::Sqlite(source) => sqlite_error(&log_path, source),
            migrations::MigrationError::Newer { found, known } => StoreError::Corrupt {
                path: log_path.clone(),
                reason: format!(
                    "schema version {found} is newer than this crosswatch knows ({known}); upgrade crosswatch"
                ),
            },
        })?;
        let store_id: String = conn
            .query_row("SELECT store_id FROM store_identity", [], |r| r.get(0))
            .map_err(&sql)?;
        let dataset = dataset::Dataset::local(&dir.join(layout::DEFAULT_DATASET_DIR))?;
        Ok(Store {
            dir: dir.to_owned(),
            log_path,
            conn,
            dataset,
            store_id,
        })
    }

    /// Seal into (and read from) `dataset` instead of the store's `segments/` folder.
    /// The `segments` table stays the store's local index of what it sealed.
    pub fn set_dataset(&mut self, dataset: dataset::Dataset) {
        self.dataset = dataset;
    }

    /// The dataset the store seals into.
    pub fn dataset(&self) -> &dataset::Dataset {
        &self.dataset
    }

    /// This log's identity among the writers of a shared dataset.
    pub fn store_id(&self) -> &str {
        &self.store_id
    }

    /// The store's folder.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The SQLite log file.
    pub fn log_path(&self) -> &Path {
        &self.log_path
    }

    pub(crate) fn sql_err(&self, source: rusqlite::Error) -> StoreError {
        sqlite_error(&self.log_path, source)
    }

    /// The database's schema version (`PRAGMA user_version`).
    pub fn schema_version(&self) -> Result<u32> {
        self.conn
            .query_row("PRAGMA user_version", [], |r| r.get(0))
            .map_err(|e| self.sql_err(e))
    }

    /// Appends an imported trajectory file as one run, atomically: either the run
    /// with all its objects and points is committed, or nothing is.
    pub fn append_trajectory_import(
        &mut self,
        run: &NewRun,
        tracks: &[ImportedTrack],
    ) -> Result<AppendOutcome> {
        layout::validate_site_name(&run.site)?;
        let run_key = run.run_key();
        let sql = sql_error(self.log_path());
        let tx = self
            .conn
            .transaction_with_behavior(TransactionBehavior::Immediate)
            .map_err(&sql)?;
        if let Some(run_id) = find_run(&tx, &run_key).map_err(&sql)? {
            return Ok(AppendOutcome::AlreadyPresent { run_id });
        }
        let run_id = insert_run(&tx, run, &run_key).map_err(&sql)?;
        let mut points = 0u64;
        {
            let mut insert_object = tx
                .prepare("INSERT INTO objects (run_id, source_track_id, class) VALUES (?1, ?2, ?3)")
                .map_err(&sql)?;
            let mut insert_point = tx
                .prepare(
                    "INSERT INTO trajectory_points (object_id, t_s, x_m, y_m) VALUES (?1, ?2, ?3, ?4)",
                )
                .map_err(&sql)?;
            for track in tracks {
                insert_object
                    .execute(params![run_id, track.source_track_id, track.class.as_str()])
                    .map_err(&sql)?;
                let object_id = tx.last_insert_rowid();
                for p in &track.points {
                    insert_point
                        .execute(params![object_id, p.t_s, p.x_m, p.y_m])
                        .map_err(&sql)?;
                    points += 1;
                }
            }
        }
        crate::failpoint::hit("commit.import")?;
        tx.commit().map_err(&sql)?;
        Ok(AppendOutcome::Added {
            run_id,
            objects: tracks.len() as u64,
            points,
        })
    }

    /// All runs, oldest first.
    pub fn runs(&self) -> Result<Vec<RunRecord>> {
        let mut stmt = self
            .conn
            .prepare(
                "SELECT run_id, run_key, kind, site, source_path, content_sha256, params_json, \
                 software_version, created_at FROM runs ORDER BY run_id",
            )
            .map_err(|e| self.sql_err(e))?;
        let rows = stmt
            .query_map([], |r| {
                Ok(RunRecord {
                    run_id: r.get(0)?,
                    run_key: r.get(1)?,
                    kind: r.get(2)?,
                    site: r.get(3)?,
                    source_path: r.get(4)?,
                    content_sha256: r.get(5)?,
                    params_json: r.get(6)?,
                    software_version: r.get(7)?,
                    created_at: r.get(8)?,
                })
            })
            .and_then(|rows| rows.collect::<Result<Vec<_>, _>>())
            .map_err(|e| self.sql_err(e))?;
        Ok(rows)
    }

    /// Number of rows in a log table (for reports and tests).
    pub fn count_rows(&self, table: &str) -> Result<u64> {
        if !table.chars().all(|c| c.is_ascii_lowercase() || c == '_') {
            return Err(StoreError::Internal(format!("bad table name {table:?}")));
        }
        self.conn
            .query_row(&format!("SELECT count(*) FROM {table}"), [], |r| {
                r.get::<_, i64>(0)
            })
            .map(|n| n as u64)
            .map_err(|e| self.sql_err(e))
    }

    /// Appends a formula set unless an identical one exists. Returns its version and
    /// whether it is new.
    pub fn append_formula_set(&mut self, params: &FormulaParams) -> Result<(i64, bool)> {
        params.validate()?;
        let hash = params.sha256();
        let sql = sql_error(self.log_path());
        let tx = self
            .conn
            .transaction_with_behavior(TransactionBehavior::Immediate)
            .map_err(&sql)?;
        let existing: Option<i64> = tx
            .query_row(
                "SELECT formula_version FROM formula_sets WHERE params_sha256 = ?1",
                [&hash],
                |r| r.get(0),
            )
            .optional()
            .map_err(&sql)?;
        if let Some(v) = existing {
            return Ok((v, false));
        }
        tx.execute(
            &format!(
                "INSERT INTO formula_sets (params_sha256, params_json, created_at) VALUES (?1, ?2, {NOW})"
            ),
            params![hash, params.canonical_json()],
        )
        .map_err(&sql)?;
        let version = tx.last_insert_rowid();
        crate::failpoint::hit("commit.formula")?;
        tx.commit().map_err(&sql)?;
        Ok((version, true))
    }

    /// Every formula set, oldest first.
    pub fn formula_sets(&self) -> Result<Vec<(i64, FormulaParams)>> {
        let mut stmt = self
            .conn
            .prepare(
                "SELECT formula_version, params_json FROM formula_sets ORDER BY formula_version",
            )
            .map_err(|e| self.sql_err(e))?;
        let rows: Vec<(i64, String)> = stmt
            .query_map([], |r| Ok((r.get(0)?, r.get(1)?)))
            .and_then(|rows| rows.collect::<Result<Vec<_>, _>>())
            .map_err(|e| self.sql_err(e))?;
        rows.into_iter()
            .map(|(v, json)| {
                FormulaParams::from_json(&json)
                    .map(|p| (v, p))
                    .map_err(|e| StoreError::Corrupt {
                        path: self.log_path.clone(),
                        reason: format!("formula set {v}: {e}"),
                    })
            })
            .collect()
    }

    /// Records materialised view files (already durable) for a formula version, in one
    /// transaction. A view already listed at the same formula version and input
    /// watermark — a concurrent derive of the same input that finished first — is
    /// kept as it is when it lists the same file with the same content (derivation is
    /// deterministic); anything else is refused as corrupt. Returns the views added.
    pub fn append_derivations(&mut self, records: &[DerivationRecord]) -> Result<usize> {
        let sql = sql_error(self.log_path());
        let tx = self
            .conn
            .transaction_with_behavior(TransactionBehavior::Immediate)
            .map_err(&sql)?;
        let mut added = 0;
        {
            let mut find = tx
                .prepare(
                    "SELECT path, sha256 FROM derivations \
                     WHERE formula_version = ?1 AND view_name = ?2 AND input_watermark = ?3",
                )
                .map_err(&sql)?;
            let mut insert = tx
                .prepare(&format!(
                    "INSERT INTO derivations (formula_version, view_name, input_watermark, path, rows, \
                     bytes, sha256, input_rows, created_at) VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, {NOW})"
                ))
                .map_err(&sql)?;
            for d in records {
                let listed: Option<(String, String)> = find
                    .query_row(
                        params![d.formula_version, d.view_name, d.input_watermark],
                        |r| Ok((r.get(0)?, r.get(1)?)),
                    )
                    .optional()
                    .map_err(&sql)?;
                match listed {
                    Some((path, sha256)) if path == d.path && sha256 == d.sha256 => continue,
                    Some((path, sha256)) => {
                        return Err(StoreError::Corrupt {
                            path: self.dir.join(&d.path),
                            reason: format!(
                                "view {} of formula version {} at input watermark {} is already listed as {path} (sha256 {sha256}), \
                                 and this derivation made sha256 {}: derivation is not deterministic",
                                d.view_name, d.formula_version, d.input_watermark, d.sha256
                            ),
                        });
                    }
                    None => {}
                }
                insert
                    .execute(params![
                        d.formula_version,
                        d.view_name,
                        d.input_watermark,
                        d.path,
                        d.rows as i64,
                        d.bytes as i64,
                        d.sha256,
                        d.input_rows as i64
                    ])
                    .map_err(&sql)?;
                added += 1;
            }
        }
        crate::failpoint::hit("commit.derivations")?;
        tx.commit().map_err(&sql)?;
        Ok(added)
    }

    /// The newest segment id: what a derivation made now would have read.
    pub fn segment_watermark(&self) -> Result<i64> {
        self.conn
            .query_row(
                "SELECT coalesce(max(segment_id), 0) FROM segments",
                [],
                |r| r.get(0),
            )
            .map_err(|e| self.sql_err(e))
    }

    /// Every materialised view file, by formula version then view.
    pub fn derivations(&self) -> Result<Vec<DerivationRecord>> {
        let mut stmt = self
            .conn
            .prepare(
                "SELECT formula_version, view_name, input_watermark, path, rows, bytes, sha256, \
                 input_rows FROM derivations ORDER BY formula_version, view_name, input_watermark",
            )
            .map_err(|e| self.sql_err(e))?;
        stmt.query_map([], |r| {
            Ok(DerivationRecord {
                formula_version: r.get(0)?,
                view_name: r.get(1)?,
                input_watermark: r.get(2)?,
                path: r.get(3)?,
                rows: r.get::<_, i64>(4)? as u64,
                bytes: r.get::<_, i64>(5)? as u64,
                sha256: r.get(6)?,
                input_rows: r.get::<_, i64>(7)? as u64,
            })
        })
        .and_then(|rows| rows.collect::<Result<Vec<_>, _>>())
        .map_err(|e| self.sql_err(e))
    }

    pub(crate) fn conn_mut(&mut self) -> &mut Connection {
        &mut self.conn
    }

    pub(crate) fn conn_ref(&self) -> &Connection {
        &self.conn
    }
}
