//! Sealing: copying log rows not yet sealed into immutable Parquet segments of the
//! store's dataset, partitioned by table, site, UTC date and camera, one file per run
//! and partition (`docs/dataset.md`).
//!
//! The order of a seal, and what a crash at each step leaves:
//! 1. remove this store's files that nothing lists (a crash before step 3 left them);
//! 2. read the rows above the table's high-water mark in one snapshot, write each
//!    segment to a temporary file, fsync, rename, fsync the folder — a crash here
//!    leaves unlisted files, invisible to readers, removed by step 1 next time;
//! 3. list the segments and the batch's manifest in the log, and commit — the commit
//!    point;
//! 4. write the manifest to the dataset and log that it is written — a crash before
//!    that leaves a listed batch without a manifest, written by the next seal, the
//!    next opening of the store (`Store::recover`) or `crosswatch repair`.
//!
//! Readers see a batch once its manifest exists, so never a part of one, and never
//! a row twice: a batch's rows are listed once, by the commit.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use arrow::array::{ArrayRef, Float64Builder, Int64Builder, StringBuilder};
use arrow::datatypes::{DataType, SchemaRef};
use arrow::record_batch::RecordBatch;
use crosswatch_schema::layout;
use rusqlite::{TransactionBehavior, params};

use crate::dataset::{DatasetManifest, MANIFEST_FORMAT, ManifestFile, SegmentWriter};
use crate::parquet_file::sync_dir;
use crate::{Result, Store, StoreError, failpoint, sql_error};

/// Rows per Arrow batch written into a segment.
const BATCH_ROWS: usize = 65_536;

/// A sealed segment as listed in the manifest.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SegmentRecord {
    pub table_name: String,
    pub site: String,
    pub date: String,
    /// Relative to the dataset root.
    pub path: String,
    /// The seal covered log rows `first_row_id..=last_row_id` of the table.
    pub first_row_id: i64,
    pub last_row_id: i64,
    pub rows: u64,
    pub bytes: u64,
    pub sha256: String,
}

/// How to read one sealed table out of the log. Column order = the Arrow schema's
/// (ending with the run key), then the run's camera; column 0 is the row id,
/// `site_col` the site, `t_col` the time in Unix seconds.
struct SealSpec {
    table: &'static str,
    id_column: &'static str,
    select: &'static str,
    site_col: usize,
    t_col: usize,
}

const SPECS: [SealSpec; 2] = [
    SealSpec {
        table: "trajectory_points",
        id_column: "point_id",
        select: "SELECT p.point_id, o.run_id, r.site, p.object_id, o.class, p.t_s, p.x_m, p.y_m, \
                 r.run_key, o.source_track_id, r.camera \
                 FROM trajectory_points p JOIN objects o ON o.object_id = p.object_id \
                 JOIN runs r ON r.run_id = o.run_id \
                 WHERE p.point_id > ?1 AND p.point_id <= ?2 ORDER BY p.point_id",
        site_col: 2,
        t_col: 5,
    },
    SealSpec {
        table: "world_points",
        id_column: "world_point_id",
        select: "SELECT w.world_point_id, o.run_id, r.site, w.object_id, o.class, w.t_s, w.x_m, \
                 w.y_m, w.sigma, w.cameras, w.calibration_id, r.run_key, o.source_track_id, r.camera \
                 FROM world_points w JOIN objects o ON o.object_id = w.object_id \
                 JOIN runs r ON r.run_id = o.run_id \
                 WHERE w.world_point_id > ?1 AND w.world_point_id <= ?2 ORDER BY w.world_point_id",
        site_col: 2,
        t_col: 5,
    },
];

pub(crate) enum Column {
    I64(Int64Builder),
    /// A nullable Int64.
    OptI64(Int64Builder),
    F64(Float64Builder),
    Str(StringBuilder),
    /// A nullable Utf8.
    OptStr(StringBuilder),
}

impl Column {
    pub(crate) fn new(field: &arrow::datatypes::Field) -> Result<Column> {
        Ok(match field.data_type() {
            DataType::Int64 if field.is_nullable() => Column::OptI64(Int64Builder::new()),
            DataType::Int64 => Column::I64(Int64Builder::new()),
            DataType::Float64 => Column::F64(Float64Builder::new()),
            DataType::Utf8 if field.is_nullable() => Column::OptStr(StringBuilder::new()),
            DataType::Utf8 => Column::Str(StringBuilder::new()),
            other => return Err(StoreError::Internal(format!("unsealable type {other}"))),
        })
    }

    pub(crate) fn push(&mut self, row: &rusqlite::Row<'_>, i: usize) -> rusqlite::Result<()> {
        match self {
            Column::I64(b) => b.append_value(row.get::<_, i64>(i)?),
            Column::OptI64(b) => b.append_option(row.get::<_, Option<i64>>(i)?),
            Column::F64(b) => b.append_value(row.get::<_, f64>(i)?),
            Column::Str(b) => b.append_value(row.get::<_, String>(i)?),
            Column::OptStr(b) => b.append_option(row.get::<_, Option<String>>(i)?),
        }
        Ok(())
    }

    pub(crate) fn finish(&mut self) -> ArrayRef {
        match self {
            Column::I64(b) | Column::OptI64(b) => Arc::new(b.finish()),
            Column::F64(b) => Arc::new(b.finish()),
            Column::Str(b) | Column::OptStr(b) => Arc::new(b.finish()),
        }
    }
}

struct Partition {
    writer: SegmentWriter,
    columns: Vec<Column>,
    pending: usize,
}

impl Partition {
    fn flush(&mut self, schema: &SchemaRef) -> Result<()> {
        if self.pending == 0 {
            return Ok(());
        }
        let arrays = self.columns.iter_mut().map(Column::finish).collect();
        let batch = RecordBatch::try_new(schema.clone(), arrays)
            .map_err(|e| StoreError::Internal(format!("segment batch: {e}")))?;
        self.pending = 0;
        self.writer.write(&batch)
    }
}

impl Store {
    /// Seals every table's unsealed rows. Returns the segments written.
    ///
    /// Seals of one store run one at a time (an exclusive lock on its `seal.lock`
    /// file; a second waits), and hold SQLite's write lock only to list what they
    /// wrote: ingest batches, derivations and other writers go on meanwhile.
    pub fn seal(&mut self) -> Result<Vec<SegmentRecord>> {
        let _lock = self.seal_lock()?;
        self.publish_pending()?;
        self.remove_own_strays()?;
        let mut written = Vec::new();
        for spec in &SPECS {
            written.extend(self.seal_table(spec)?);
        }
        Ok(written)
    }

    /// Takes the store's seal lock, held until the returned file is dropped (the
    /// kernel releases it when the process dies, so a crash never leaves it held).
    pub(crate) fn seal_lock(&self) -> Result<std::fs::File> {
        let path = self.dir().join(SEAL_LOCK);
        let file = std::fs::OpenOptions::new()
            .create(true)
            .truncate(false)
            .write(true)
            .open(&path)
            .map_err(|source| StoreError::Io {
                path: path.clone(),
                source,
            })?;
        file.lock()
            .map_err(|source| StoreError::Io { path, source })?;
        Ok(file)
    }

    /// Writes the dataset manifests of sealed batches that the log lists but that a
    /// crash kept from being written (the log is the commit point; a manifest is its
    /// deterministic copy). Only manifests of the store's current dataset. Returns
    /// how many were written.
    pub fn publish_pending(&mut self) -> Result<usize> {
        let pending = self.pending_manifests()?;
        let url = self.dataset().url().to_string();
        let mut published = 0;
        for (manifest_id, dataset_url, path, json) in pending {
            if dataset_url != url {
                continue;
            }
            self.dataset().put_manifest_bytes(&path, json.as_bytes())?;
            failpoint::hit("commit.publish")?;
            self.conn_ref()
                .execute(
                    &format!(
                        "INSERT OR IGNORE INTO manifests_published (manifest_id, published_at) \
                         VALUES (?1, {})",
                        crate::NOW
                    ),
                    [manifest_id],
                )
                .map_err(|e| self.sql_err(e))?;
            published += 1;
        }
        Ok(published)
    }

    /// Sealed batches whose manifest is not yet written: (id, dataset URL, path, JSON).
    pub(crate) fn pending_manifests(&self) -> Result<Vec<(i64, String, String, String)>> {
        let mut stmt = self
            .conn_ref()
            .prepare(
                "SELECT m.manifest_id, m.dataset_url, m.path, m.json FROM manifests m \
                 LEFT JOIN manifests_published p ON p.manifest_id = m.manifest_id \
                 WHERE p.manifest_id IS NULL ORDER BY m.manifest_id",
            )
            .map_err(|e| self.sql_err(e))?;
        stmt.query_map([], |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?, r.get(3)?)))
            .and_then(|rows| rows.collect::<Result<Vec<_>, _>>())
            .map_err(|e| self.sql_err(e))
    }

    /// Segments of one table, in the order they were sealed.
    pub fn segments(&self, table: &str) -> Result<Vec<SegmentRecord>> {
        let mut stmt = self
            .conn_ref()
            .prepare(
                "SELECT table_name, site, date, path, first_row_id, last_row_id, rows, bytes, sha256 \
                 FROM segments WHERE table_name = ?1 ORDER BY segment_id",
            )
            .map_err(|e| self.sql_err(e))?;
        stmt.query_map([table], |r| {
            Ok(SegmentRecord {
                table_name: r.get(0)?,
                site: r.get(1)?,
                date: r.get(2)?,
                path: r.get(3)?,
                first_row_id: r.get(4)?,
                last_row_id: r.get(5)?,
                rows: r.get::<_, i64>(6)? as u64,
                bytes: r.get::<_, i64>(7)? as u64,
                sha256: r.get(8)?,
            })
        })
        .and_then(|rows| rows.collect::<Result<Vec<_>, _>>())
        .map_err(|e| self.sql_err(e))
    }

    /// Removes this store's files in a local dataset that nothing lists (left by a
    /// seal that crashed before its commit). Call with the seal lock held.
    pub(crate) fn remove_own_strays(&self) -> Result<usize> {
        let Some(root) = self.dataset().local_dir() else {
            return Ok(0);
        };
        let listed: Vec<String> = self
            .conn_ref()
            .prepare("SELECT path FROM segments")
            .and_then(|mut s| s.query_map([], |r| r.get(0))?.collect())
            .map_err(|e| self.sql_err(e))?;
        remove_unlisted(root, &listed, &layout::writer_tag(self.store_id()))
    }

    fn seal_table(&mut self, spec: &SealSpec) -> Result<Vec<SegmentRecord>> {
        let schema = layout::sealed_schema(spec.table)
            .ok_or_else(|| StoreError::Internal(format!("no schema for {}", spec.table)))?;
        let staging_dir = self.dir().join(".staging");
        let dataset = self.dataset().clone();
        let writer = self.store_id().to_owned();
        let sql = sql_error(self.log_path());

        // Read in one snapshot without the write lock (WAL: writers go on).
        let read = self.conn_mut().transaction().map_err(&sql)?;
        let high_water: i64 = read
            .query_row(
                "SELECT coalesce(max(last_row_id), 0) FROM segments WHERE table_name = ?1",
                [spec.table],
                |r| r.get(0),
            )
            .map_err(&sql)?;
        let newest: i64 = read
            .query_row(
                &format!(
                    "SELECT coalesce(max({}), 0) FROM {}",
                    spec.id_column, spec.table
                ),
                [],
                |r| r.get(0),
            )
            .map_err(&sql)?;
        if newest <= high_water {
            return Ok(Vec::new());
        }
        let (first, last) = (high_water + 1, newest);
        // The select lists the schema's columns, then the camera (a partition value).
        let run_key_col = schema
            .index_of("run_key")
            .map_err(|e| StoreError::Internal(e.to_string()))?;
        let camera_col = schema.fields().len();

        // (site, date, camera, run key) → the file being written.
        type Key = (String, String, String, String);
        let mut parts: BTreeMap<Key, Partition> = BTreeMap::new();
        {
            let mut stmt = read.prepare(spec.select).map_err(&sql)?;
            let mut rows = stmt.query(params![high_water, newest]).map_err(&sql)?;
            while let Some(row) = rows.next().map_err(&sql)? {
                let site: String = row.get(spec.site_col).map_err(&sql)?;
                let t_s: f64 = row.get(spec.t_col).map_err(&sql)?;
                let run_key: String = row.get(run_key_col).map_err(&sql)?;
                let camera: Option<String> = row.get(camera_col).map_err(&sql)?;
                let camera = layout::camera_partition(camera.as_deref())?;
                let key = (site, layout::utc_date(t_s), camera, run_key);
                if !parts.contains_key(&key) {
                    let relative_path = layout::segment_path(
                        spec.table, &key.0, &key.1, &key.2, &key.3, &writer, first, last,
                    );
                    let segment =
                        dataset.create_segment(relative_path, schema.clone(), &staging_dir)?;
                    let columns = schema
                        .fields()
                        .iter()
                        .map(|f| Column::new(f))
                        .collect::<Result<Vec<_>>>()?;
                    parts.insert(
                        key.clone(),
                        Partition {
                            writer: segment,
                            columns,
                            pending: 0,
                        },
                    );
                }
                let part = parts.get_mut(&key).expect("inserted above");
                for (i, col) in part.columns.iter_mut().enumerate() {
                    col.push(row, i).map_err(&sql)?;
                }
                part.pending += 1;
                if part.pending >= BATCH_ROWS {
                    part.flush(&schema)?;
                }
            }
        }
        read.commit().map_err(&sql)?;

        let mut files = Vec::new();
        for ((site, date, camera, run_key), mut part) in parts {
            part.flush(&schema)?;
            let path = part.writer.relative_path().to_owned();
            let info = dataset.finish_segment(part.writer)?;
            files.push(ManifestFile {
                path,
                site,
                date,
                camera,
                run_key,
                first_row_id: first,
                last_row_id: last,
                rows: info.rows,
                bytes: info.bytes,
                sha256: info.sha256,
            });
        }
        // Every file is durable. The log lists them (the commit point), then the
        // manifest makes them visible to readers.
        let manifest = DatasetManifest {
            format: MANIFEST_FORMAT,
            table: spec.table.to_owned(),
            writer: Some(writer),
            files,
        };
        let (manifest_path, manifest_bytes) = manifest.to_bytes()?;
        let manifest_json = String::from_utf8(manifest_bytes)
            .map_err(|e| StoreError::Internal(format!("manifest JSON: {e}")))?;
        let records: Vec<SegmentRecord> = manifest
            .files
            .into_iter()
            .map(|f| SegmentRecord {
                table_name: spec.table.to_owned(),
                site: f.site,
                date: f.date,
                path: f.path,
                first_row_id: f.first_row_id,
                last_row_id: f.last_row_id,
                rows: f.rows,
                bytes: f.bytes,
                sha256: f.sha256,
            })
            .collect();
        let tx = self
            .conn_mut()
            .transaction_with_behavior(TransactionBehavior::Immediate)
            .map_err(&sql)?;
        let still: i64 = tx
            .query_row(
                "SELECT coalesce(max(last_row_id), 0) FROM segments WHERE table_name = ?1",
                [spec.table],
                |r| r.get(0),
            )
            .map_err(&sql)?;
        if still != high_water {
            return Err(StoreError::Internal(format!(
                "{}: another seal listed {} rows while this one held the seal lock",
                spec.table, still
            )));
        }
        {
            let mut insert = tx
                .prepare(&format!(
                    "INSERT INTO segments (table_name, site, date, path, first_row_id, last_row_id, \
                     rows, bytes, sha256, created_at) VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, {})",
                    crate::NOW
                ))
                .map_err(&sql)?;
            for r in &records {
                insert
                    .execute(params![
                        r.table_name,
                        r.site,
                        r.date,
                        r.path,
                        r.first_row_id,
                        r.last_row_id,
                        r.rows as i64,
                        r.bytes as i64,
                        r.sha256
                    ])
                    .map_err(&sql)?;
            }
            tx.execute(
                &format!(
                    "INSERT INTO manifests (dataset_url, table_name, path, json, created_at) \
                     VALUES (?1, ?2, ?3, ?4, {})",
                    crate::NOW
                ),
                params![
                    dataset.url().to_string(),
                    spec.table,
                    manifest_path,
                    manifest_json
                ],
            )
            .map_err(&sql)?;
        }
        failpoint::hit("commit.seal")?;
        tx.commit().map_err(&sql)?;
        self.publish_pending()?;
        Ok(records)
    }
}

/// The file a store's seals lock, in its folder.
const SEAL_LOCK: &str = "seal.lock";

/// Deletes the files under `dataset_dir`'s `table=…` folders whose names carry
/// `writer_tag` (this store's) and that `listed` (paths relative to `dataset_dir`)
/// does not name: segments and temporary files of a seal that crashed before its
/// commit. Other writers' files are never touched. Returns how many were removed.
fn remove_unlisted(dataset_dir: &Path, listed: &[String], writer_tag: &str) -> Result<usize> {
    let listed: std::collections::HashSet<PathBuf> =
        listed.iter().map(|p| dataset_dir.join(p)).collect();
    let mut stack: Vec<PathBuf> = match std::fs::read_dir(dataset_dir) {
        Ok(entries) => entries
            .filter_map(|e| e.ok())
            .map(|e| e.path())
            .filter(|p| {
                p.is_dir()
                    && p.file_name()
                        .is_some_and(|n| n.to_string_lossy().starts_with("table="))
            })
            .collect(),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(0),
        Err(source) => {
            return Err(StoreError::Io {
                path: dataset_dir.to_owned(),
                source,
            });
        }
    };
    let mut count = 0;
    while let Some(dir) = stack.pop() {
        let entries = match std::fs::read_dir(&dir) {
            Ok(e) => e,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => continue,
            Err(source) => return Err(StoreError::Io { path: dir, source }),
        };
        let mut removed = false;
        for entry in entries {
            let entry = entry.map_err(|source| StoreError::Io {
                path: dir.clone(),
                source,
            })?;
            let path = entry.path();
            if path.is_dir() {
                stack.push(path);
                continue;
            }
            let name = entry.file_name().to_string_lossy().into_owned();
            let ours =
                (name.ends_with(".parquet") || name.ends_with(".tmp")) && name.contains(writer_tag);
            if ours && !listed.contains(&path) {
                failpoint::hit("stray.remove")?;
                std::fs::remove_file(&path).map_err(|source| StoreError::Io {
                    path: path.clone(),
                    source,
                })?;
                removed = true;
                count += 1;
            }
        }
        if removed {
            sync_dir(&dir)?;
        }
    }
    Ok(count)
}
