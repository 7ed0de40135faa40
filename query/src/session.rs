//! A DataFusion session over a store: the sealed segments as tables, `positions`
//! as a view over them, each derived view's materialised files, and the UDFs.
//!
//! | name | what |
//! |---|---|
//! | `trajectory_points`, `world_points` | sealed segments the dataset's manifests name; partition columns `site`, `date`, `camera` |
//! | `positions` | view: every ground-plane position (per-camera runs of a fused run excluded: the fused run's points stand for them) |
//! | `fused_camera_runs` | run_key of every per-camera run some fused run combines |
//! | `formula_sets` | formula_version, params_sha256, params_json |
//! | `runs` | one row per run: run_id, run_key, kind, site, camera, source, content hash, parameters, software version, created_at, objects, frames, status |
//! | `calibrations` | one row per camera calibration version: calibration_id, site, camera, version, model_json, created_at |
//! | `track_days` | one row per road user and UTC day: first and last instant, samples (the index partitioned derivation plans with) |
//! | `VIEW_all` | every formula version of a derived view (column `formula_version`) |
//! | `VIEW` | the selected formula version (default: the newest derived) |

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;
use std::sync::Arc;

use arrow::array::{Int64Array, RecordBatch, StringArray};
use arrow::datatypes::{DataType, Field, Schema, SchemaRef};
use crosswatch_schema::layout;
use crosswatch_store::{Dataset, ManifestFile, Store};
use datafusion::datasource::MemTable;
use datafusion::execution::context::SQLOptions;
use datafusion::execution::object_store::ObjectStoreUrl;
use datafusion::prelude::{ParquetReadOptions, SessionConfig, SessionContext};

use crate::manifest_table::{ListedFile, ManifestTable};
use crate::views::{TRACK_DAYS, all_view_names, positions_view_sql};
use crate::{QueryError, Result, udf};

/// An open query session.
pub struct Session {
    pub ctx: SessionContext,
    /// The formula version the unsuffixed view names show (None: nothing derived yet).
    pub formula_version: Option<i64>,
    /// Every formula version with derived views, ascending (`VIEW_all` holds them).
    pub derived_versions: Vec<i64>,
    /// Rows of every published derived file, as its partition's manifest records them.
    pub derived_rows: Vec<DerivedRows>,
}

/// The rows of one derived file, from its partition's manifest.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DerivedRows {
    pub view: String,
    /// None for the formula-independent `track_days`.
    pub formula_version: Option<i64>,
    pub site: String,
    pub date: String,
    pub rows: u64,
}

impl Session {
    /// Rows of `view` in formula `version` (of one `site`, or all), summed from the
    /// manifests: `SELECT count(*) FROM {view}_all WHERE formula_version = …` without
    /// reading a file.
    pub fn derived_row_count(&self, view: &str, version: i64, site: Option<&str>) -> u64 {
        self.derived_rows
            .iter()
            .filter(|r| {
                r.view == view
                    && r.formula_version == Some(version)
                    && site.is_none_or(|s| s == r.site)
            })
            .map(|r| r.rows)
            .sum()
    }

    /// The (site, date) partitions of formula `version` that hold `view`.
    pub fn partitions_with(&self, view: &str, version: i64) -> BTreeSet<(&str, &str)> {
        self.derived_rows
            .iter()
            .filter(|r| r.view == view && r.formula_version == Some(version))
            .map(|r| (r.site.as_str(), r.date.as_str()))
            .collect()
    }
}

/// A bare context with crosswatch's UDFs and configuration.
pub fn new_context() -> SessionContext {
    let config = SessionConfig::new()
        .with_target_partitions(std::thread::available_parallelism().map_or(2, |n| n.get()))
        .with_information_schema(true);
    let ctx = SessionContext::new_with_config(config);
    udf::register(&ctx);
    ctx
}

/// Registers Parquet files (absolute paths) as a table; an empty table when none.
pub async fn register_files(
    ctx: &SessionContext,
    name: &str,
    files: &[String],
    schema: SchemaRef,
) -> Result<()> {
    for f in files {
        if !Path::new(f).is_file() {
            return Err(QueryError::Request(format!(
                "{f}: listed in the store's manifest but missing (run `crosswatch check`)"
            )));
        }
    }
    if files.is_empty() {
        let empty = MemTable::try_new(schema, vec![vec![]])?;
        ctx.register_table(name, Arc::new(empty))?;
    } else {
        let options = ParquetReadOptions::default()
            .schema(&schema)
            .skip_metadata(true);
        let df = ctx.read_parquet(files.to_vec(), options).await?;
        ctx.register_table(name, df.into_view())?;
    }
    Ok(())
}

/// The absolute path of a file the manifest lists (`relative` to the store folder, of
/// `bytes` bytes), after checking that it is there and has the listed size: a file
/// truncated or replaced behind the store's back is refused by name instead of being
/// read as fewer rows (the full sha256 check is `crosswatch check`).
fn listed_file(store: &Store, relative: &str, bytes: u64) -> Result<String> {
    let full = store.dir().join(relative);
    let shown = full.to_string_lossy().into_owned();
    match std::fs::metadata(&full) {
        Ok(m) if m.is_file() && m.len() == bytes => Ok(shown),
        Ok(m) if m.is_file() => Err(QueryError::Request(format!(
            "{shown}: {} bytes, the store's manifest says {bytes} (truncated or replaced; run `crosswatch check`)",
            m.len()
        ))),
        _ => Err(QueryError::Request(format!(
            "{shown}: listed in the store's manifest but missing (run `crosswatch check`)"
        ))),
    }
}

/// Registers the sealed tables (the segment files the store's dataset manifests name,
/// each checked to be there with its listed size) and the `positions` view.
pub async fn register_inputs(ctx: &SessionContext, store: &Store) -> Result<()> {
    let dataset = store.dataset();
    let mut files = Vec::new();
    for table in layout::SEALED_TABLES {
        for f in dataset.listed_segments(table)? {
            files.push((table.to_owned(), f));
        }
    }
    register_segments(ctx, dataset, &files, &store.fused_camera_runs()?).await
}

/// Registers `files` ((table, file) of the dataset, each checked to be there with
/// its listed size) as the sealed tables, `fused_camera_runs` and the `positions`
/// view: what a derived partition reads (its days' files) or a session (all).
pub async fn register_segments(
    ctx: &SessionContext,
    dataset: &Dataset,
    files: &[(String, ManifestFile)],
    fused_camera_runs: &[String],
) -> Result<()> {
    let (object_store, store_url) = dataset.object_store();
    if dataset.local_dir().is_none() {
        let _ = ctx.register_object_store(&store_url, object_store);
    }
    let object_store_url = ObjectStoreUrl::parse(store_url.as_str())?;
    for table in layout::SEALED_TABLES {
        let schema = layout::sealed_schema(table)
            .ok_or_else(|| QueryError::Internal(format!("no schema for {table}")))?;
        let mut listed = Vec::new();
        for (_, f) in files.iter().filter(|(t, _)| t == table) {
            let shown = dataset.display(&f.path);
            match dataset.size_of(&f.path)? {
                Some(n) if n == f.bytes => {}
                Some(n) => {
                    return Err(QueryError::Request(format!(
                        "{shown}: {n} bytes, the dataset's manifest says {} (truncated or replaced; run `crosswatch check`)",
                        f.bytes
                    )));
                }
                None => {
                    return Err(QueryError::Request(format!(
                        "{shown}: listed in the dataset's manifest but missing (run `crosswatch check`)"
                    )));
                }
            }
            let object_path = dataset.object_path(&f.path)?.to_string();
            listed.push(ListedFile::new(object_path, f));
        }
        let provider = ManifestTable::new(object_store_url.clone(), &schema, listed);
        ctx.register_table(table, Arc::new(provider))?;
    }
    // Per-camera runs combined by a fused run: their single-view world points stay
    // queryable in `world_points`, but `positions` takes the fused ones instead.
    let fused_inputs = Arc::new(Schema::new(vec![Field::new(
        "run_key",
        DataType::Utf8,
        false,
    )]));
    let runs = RecordBatch::try_new(
        fused_inputs.clone(),
        vec![Arc::new(StringArray::from(fused_camera_runs.to_vec()))],
    )?;
    let table = MemTable::try_new(fused_inputs, vec![vec![runs]])?;
    ctx.register_table("fused_camera_runs", Arc::new(table))?;
    ctx.sql(&positions_view_sql()).await?;
    Ok(())
}

/// Opens a session with every table and view. `formula_version` picks what the
/// unsuffixed view names show; by default the newest version that was derived.
pub async fn open(store: &Store, formula_version: Option<i64>) -> Result<Session> {
    let ctx = new_context();
    register_inputs(&ctx, store).await?;

    let sets = store.formula_sets()?;
    let schema = Arc::new(Schema::new(vec![
        Field::new("formula_version", DataType::Int64, false),
        Field::new("params_sha256", DataType::Utf8, false),
        Field::new("params_json", DataType::Utf8, false),
    ]));
    let batch = RecordBatch::try_new(
        schema.clone(),
        vec![
            Arc::new(Int64Array::from_iter_values(sets.iter().map(|s| s.0))),
            Arc::new(StringArray::from_iter_values(
                sets.iter().map(|s| s.1.sha256()),
            )),
            Arc::new(StringArray::from_iter_values(
                sets.iter().map(|s| s.1.canonical_json()),
            )),
        ],
    )?;
    ctx.register_table(
        "formula_sets",
        Arc::new(MemTable::try_new(schema, vec![vec![batch]])?),
    )?;
    for table in crosswatch_store::CATALOGUE_TABLES {
        let batch = store.catalogue_table(table)?;
        let provider = MemTable::try_new(batch.schema(), vec![vec![batch]])?;
        ctx.register_table(table, Arc::new(provider))?;
    }

    // Derived views: the files the published partitions name (every formula
    // version, and the formula-independent `track_days`).
    let mut files_of: BTreeMap<&str, Vec<String>> = BTreeMap::new();
    let mut derived_versions: Vec<i64> = Vec::new();
    let mut derived_rows: Vec<DerivedRows> = Vec::new();
    let partitions = crosswatch_store::derived_partitions(store.dir())?;
    for p in &partitions {
        if let Some(v) = p.formula_version {
            derived_versions.push(v);
        }
        for f in &p.files {
            files_of
                .entry(f.view.as_str())
                .or_default()
                .push(listed_file(store, &f.path, f.bytes)?);
            derived_rows.push(DerivedRows {
                view: f.view.clone(),
                formula_version: p.formula_version,
                site: p.site.clone(),
                date: p.date.clone(),
                rows: f.rows,
            });
        }
    }
    derived_versions.sort_unstable();
    derived_versions.dedup();
    let selected = match formula_version {
        Some(v) if derived_versions.contains(&v) => Some(v),
        Some(v) => {
            return Err(QueryError::Request(format!(
                "formula version {v} has not been derived (derived: {derived_versions:?}); run `crosswatch derive`"
            )));
        }
        None => derived_versions.iter().copied().max(),
    };
    if let Some(files) = files_of.get(TRACK_DAYS) {
        register_files(&ctx, TRACK_DAYS, files, union_schema(files)?).await?;
    }
    for view in all_view_names() {
        let Some(files) = files_of.get(view) else {
            continue;
        };
        let schema = union_schema(files)?;
        register_files(&ctx, &format!("{view}_all"), files, schema).await?;
        if let Some(v) = selected {
            ctx.sql(&format!(
                "CREATE VIEW {view} AS SELECT * FROM {view}_all WHERE formula_version = {v}"
            ))
            .await?;
        }
    }
    Ok(Session {
        ctx,
        formula_version: selected,
        derived_versions,
        derived_rows,
    })
}

/// The columns of all `files` (at least one): the first file's, then those only
/// later files have. Files derived before a column was added (`source_track_id`)
/// read it as NULL, and it is there whichever file comes first.
fn union_schema(files: &[String]) -> Result<SchemaRef> {
    let first = parquet_schema(Path::new(&files[0]))?;
    let mut fields: Vec<arrow::datatypes::FieldRef> = first.fields().iter().cloned().collect();
    for f in &files[1..] {
        let schema = parquet_schema(Path::new(f))?;
        for field in schema.fields() {
            if !fields.iter().any(|g| g.name() == field.name()) {
                fields.push(Arc::new(field.as_ref().clone().with_nullable(true)));
            }
        }
    }
    if fields.len() == first.fields().len() {
        return Ok(first);
    }
    Ok(Arc::new(Schema::new_with_metadata(
        fields,
        first.metadata().clone(),
    )))
}

/// The Arrow schema stored in a Parquet file.
pub fn parquet_schema(path: &Path) -> Result<SchemaRef> {
    let file = std::fs::File::open(path).map_err(|source| QueryError::Io {
        path: path.to_owned(),
        source,
    })?;
    let builder = parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder::try_new(file)
        .map_err(|e| {
            QueryError::Request(format!(
                "{}: not a readable Parquet file: {e}",
                path.display()
            ))
        })?;
    Ok(builder.schema().clone())
}

/// Runs one read-only SQL statement and collects its result. Only queries run: no
/// DDL (`CREATE …`), no DML or `COPY … TO` (which would write files, into an object
/// store's dataset too), no `SET`. Writes happen only through the commands that own
/// them (ingest, import, derive, export).
pub async fn run_sql(ctx: &SessionContext, sql: &str) -> Result<Vec<RecordBatch>> {
    Ok(read_only_frame(ctx, sql).await?.collect().await?)
}

/// Runs one read-only SQL statement (as [`run_sql`]) and streams its result batch by
/// batch, for a pass that reads more rows than it keeps.
pub async fn stream_sql(
    ctx: &SessionContext,
    sql: &str,
) -> Result<datafusion::physical_plan::SendableRecordBatchStream> {
    Ok(read_only_frame(ctx, sql).await?.execute_stream().await?)
}

async fn read_only_frame(
    ctx: &SessionContext,
    sql: &str,
) -> Result<datafusion::dataframe::DataFrame> {
    let read_only = SQLOptions::new()
        .with_allow_ddl(false)
        .with_allow_dml(false)
        .with_allow_statements(false);
    let plan = ctx.state().create_logical_plan(sql).await?;
    read_only.verify_plan(&plan).map_err(|e| {
        QueryError::Request(format!(
            "only queries run here ({}); the log and the views are written by ingest, import, derive and export",
            e.strip_backtrace()
        ))
    })?;
    Ok(ctx.execute_logical_plan(plan).await?)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write(path: &Path, columns: &[&str]) {
        let schema = Arc::new(Schema::new(
            columns
                .iter()
                .map(|c| Field::new(*c, DataType::Int64, true))
                .collect::<Vec<_>>(),
        ));
        let arrays = columns
            .iter()
            .map(|_| Arc::new(Int64Array::from(vec![1, 2])) as arrow::array::ArrayRef)
            .collect();
        let batch = RecordBatch::try_new(schema.clone(), arrays).unwrap();
        let file = std::fs::File::create(path).unwrap();
        let mut w = parquet::arrow::ArrowWriter::try_new(file, schema, None).unwrap();
        w.write(&batch).unwrap();
        w.close().unwrap();
    }

    /// A view's files derived before a column existed sit beside newer ones: the
    /// table has the column whichever file is listed first, NULL in the old files.
    #[tokio::test]
    async fn a_column_only_newer_files_have_reads_as_null_in_older_ones() {
        let dir = tempfile::tempdir().unwrap();
        let old = dir.path().join("old.parquet");
        let new = dir.path().join("new.parquet");
        write(&old, &["object_id"]);
        write(&new, &["object_id", "source_track_id"]);
        for files in [[&old, &new], [&new, &old]] {
            let files: Vec<String> = files
                .iter()
                .map(|p| p.to_string_lossy().into_owned())
                .collect();
            let schema = union_schema(&files).unwrap();
            let names: Vec<&str> = schema.fields().iter().map(|f| f.name().as_str()).collect();
            assert_eq!(names, ["object_id", "source_track_id"]);
            let ctx = SessionContext::new();
            register_files(&ctx, "v", &files, schema).await.unwrap();
            let b = ctx
                .sql("SELECT count(*), count(source_track_id) FROM v")
                .await
                .unwrap()
                .collect()
                .await
                .unwrap();
            let n = |i: usize| {
                b[0].column(i)
                    .as_any()
                    .downcast_ref::<Int64Array>()
                    .unwrap()
                    .value(0)
            };
            assert_eq!((n(0), n(1)), (4, 2));
        }
    }
}
