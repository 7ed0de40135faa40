//! Materialising every derived view for one formula version into Parquet.
//!
//! A derivation reads only the sealed log (never video), writes each view's file
//! atomically, and lists all of them in the `derivations` manifest in one
//! transaction: a crash leaves either every view of the derivation or none listed.

use std::path::Path;
use std::sync::Arc;
use std::time::Instant;

use arrow::array::{Array, Float64Array, Int64Array, RecordBatch, StringArray};
use arrow::datatypes::{DataType, Field, Schema, SchemaRef};
use crosswatch_geometry::SiteGeometry;
use crosswatch_schema::{FormulaParams, layout};
use crosswatch_store::{AtomicParquetWriter, DerivationRecord, FileInfo, Store};
use datafusion::prelude::{DataFrame, SessionContext};
use futures::StreamExt;

use crate::movements::{self, SiteViews};
use crate::pet::{PetEvent, observed_pet};
use crate::risk::InstantStats;
use crate::samples::{SpeedSamples, run_key_column, run_key_type, view_file_options};
use crate::session::{new_context, register_inputs};
use crate::views::{self, ViewKind, view_names};
use crate::{QueryError, Result};

/// What a derivation did.
#[derive(Debug, Clone)]
pub struct DeriveReport {
    pub formula_version: i64,
    /// The formula set was new to the log.
    pub new_formula_set: bool,
    /// Every view of this version was already derived from the same segments.
    pub up_to_date: bool,
    pub input_rows: u64,
    /// (view, rows, seconds). The passes after the speeds run at once, so their
    /// seconds overlap; `speeds`' are computing and writing them. `interactions` and
    /// `risk` are one pass ([`crate::risk`]): its time is the `interactions` entry's,
    /// and `risk`'s entry is the time after it (taking the file's record).
    pub views: Vec<(String, u64, f64)>,
    /// What the per-instant pass examined (None when nothing was derived).
    pub instant_stats: Option<InstantStats>,
    pub elapsed_s: f64,
}

/// Derives every view for `params` (appending the formula set if it is new).
/// `progress` is told the name of each view as it starts. No site geometry: the
/// site views ([`ViewKind::Site`]) are not derived.
pub async fn derive(
    store: &mut Store,
    params: &FormulaParams,
    progress: &mut dyn FnMut(&str),
) -> Result<DeriveReport> {
    derive_with_site(store, params, None, progress).await
}

/// [`derive`], and with a site geometry also the site views ([`ViewKind::Site`]: movements, TMC,
/// conflicts, …). The geometry is an input of the formula set: its sha256 is stored
/// as `site_geometry_sha256` in the set (replacing any value `params` had), so a
/// changed polygon is a new formula version. A set that names a geometry cannot be
/// derived without one.
pub async fn derive_with_site(
    store: &mut Store,
    params: &FormulaParams,
    site: Option<&SiteGeometry>,
    progress: &mut dyn FnMut(&str),
) -> Result<DeriveReport> {
    let started = Instant::now();
    let mut params = params.clone();
    match site {
        Some(g) => params.site_geometry_sha256 = Some(g.sha256()),
        None => {
            if let Some(h) = &params.site_geometry_sha256 {
                return Err(QueryError::Request(format!(
                    "this formula set was made with site geometry {h}: derive it with that site file"
                )));
            }
        }
    }
    let params = &params;
    let formula_views = view_names(ViewKind::Formula);
    let all_views: Vec<&str> = formula_views
        .iter()
        .copied()
        .chain(if site.is_some() {
            view_names(ViewKind::Site)
        } else {
            Vec::new()
        })
        .collect();
    let (version, new_formula_set) = store.append_formula_set(params)?;
    // Manifests are immutable and never removed: their number only grows.
    let watermark = store.dataset().manifests()?.len() as i64;
    let done: Vec<DerivationRecord> = store
        .derivations()?
        .into_iter()
        .filter(|d| d.formula_version == version && d.input_watermark == watermark)
        .collect();
    if all_views
        .iter()
        .all(|v| done.iter().any(|d| d.view_name == *v))
    {
        return Ok(DeriveReport {
            formula_version: version,
            new_formula_set,
            up_to_date: true,
            input_rows: done.first().map_or(0, |d| d.input_rows),
            views: done
                .iter()
                .map(|d| (d.view_name.clone(), d.rows, 0.0))
                .collect(),
            instant_stats: None,
            elapsed_s: started.elapsed().as_secs_f64(),
        });
    }

    let ctx = new_context();
    register_inputs(&ctx, store).await?;
    let input_rows = count(&ctx, "positions").await?;
    let threads = ctx.state().config().target_partitions();
    let dir = store.dir().to_path_buf();
    let path_of = |view: &str| {
        let relative = layout::derived_path(view, version, watermark);
        let path = dir.join(&relative);
        (relative, path)
    };
    // The speeds (every position), computed first and reused by every later pass.
    // Inside the passes objects are the derivation's own numbers (unique across
    // writers, see `SpeedSamples`); the files carry the log's ids and run keys.
    progress("speeds");
    let t0 = Instant::now();
    let speeds = crate::speeds::compute_speeds(&ctx, "positions", params.speed.window_s).await?;
    let speeds_compute_s = t0.elapsed().as_secs_f64();
    // The counts file keeps the SQL formulation's schema (planned, not run).
    let counts_schema = Arc::new(
        ctx.sql(&views::counts_sql(params, version))
            .await?
            .schema()
            .as_arrow()
            .clone(),
    );
    for view in &formula_views[1..] {
        progress(view);
    }
    // The passes over the speeds are independent: they run at once, so that one
    // pass's single-threaded stretches (sorting, grouping, building arrays) overlap
    // another's. Each pass is deterministic, so the files do not depend on how the
    // threads interleave.
    let timed = |f: &dyn Fn() -> Result<FileInfo>| -> Result<(FileInfo, f64)> {
        let t0 = Instant::now();
        let info = f()?;
        Ok((info, t0.elapsed().as_secs_f64()))
    };
    let s = &speeds;
    let (speeds_file, grid_file, counts_file, pet_result, risk_result) =
        std::thread::scope(|scope| -> Result<_> {
            let speeds_file = spawn_pass(scope, "speeds", || {
                timed(&|| crate::speeds::write_speeds(s, version, &path_of("speeds").1, threads))
            })?;
            let grid_file = spawn_pass(scope, "grid", || {
                timed(&|| {
                    write_batch(
                        &crate::grid::occupancy_grid(s, params.grid.cell_m, version)?,
                        &path_of("occupancy_grid").1,
                    )
                })
            })?;
            let counts_file = spawn_pass(scope, "counts", || {
                timed(&|| {
                    write_batch(
                        &crate::counts::counts(
                            s,
                            params.counts.interval_s,
                            version,
                            counts_schema.clone(),
                        )?,
                        &path_of("counts").1,
                    )
                })
            })?;
            let pet = spawn_pass(scope, "pet", || {
                let t0 = Instant::now();
                let trajs = s.trajectories();
                let events = observed_pet(&trajs, &params.pet, threads);
                let batch = pet_batch(&events, version)?;
                let info = write_batch(&with_log_object_ids(&batch, s)?, &path_of("pet").1)?;
                Ok((info, t0.elapsed().as_secs_f64(), trajs, events))
            })?;
            let t0 = Instant::now();
            let risk = crate::risk::derive_interactions_and_risk(
                s,
                params,
                version,
                &path_of("interactions").1,
                &path_of("risk").1,
                threads,
            )
            .map(|r| (r, t0.elapsed().as_secs_f64()));
            // Every pass is joined before any error is returned.
            let speeds_file = join_pass(speeds_file);
            let grid_file = join_pass(grid_file);
            let counts_file = join_pass(counts_file);
            let pet = join_pass(pet);
            Ok((speeds_file?, grid_file?, counts_file?, pet?, risk?))
        })?;
    let (pet_info, pet_s, trajectories, pet_events) = pet_result;
    let ((interactions_info, risk_info, stats, conflict_samples), interactions_s) = risk_result;
    let instant_stats = Some(stats);
    // `risk` was written by the interactions pass: its entry is the time after it
    // (taking the file's record), as before.
    let t0 = Instant::now();
    let risk_entry = ("risk", risk_info);
    let risk_s = t0.elapsed().as_secs_f64();
    let mut done: Vec<(&str, FileInfo, f64)> = vec![
        ("speeds", speeds_file.0, speeds_compute_s + speeds_file.1),
        ("interactions", interactions_info, interactions_s),
        ("pet", pet_info, pet_s),
        (risk_entry.0, risk_entry.1, risk_s),
        ("occupancy_grid", grid_file.0, grid_file.1),
        ("counts", counts_file.0, counts_file.1),
    ];
    debug_assert!(done.iter().map(|d| d.0).eq(formula_views.iter().copied()));

    // The site views, from the trajectories, conflicts and PET events above.
    let mut site_views: Option<SiteViews> = None;
    for &view in &all_views[formula_views.len()..] {
        progress(view);
        let t0 = Instant::now();
        let geometry = site.expect("site views only with a site");
        let views = site_views.get_or_insert_with(|| {
            movements::site_views(
                geometry,
                &trajectories,
                &conflict_samples,
                &pet_events,
                params,
            )
        });
        let info = write_batch(
            &with_log_object_ids(&views.batch(view, version)?, s)?,
            &path_of(view).1,
        )?;
        done.push((view, info, t0.elapsed().as_secs_f64()));
    }
    let mut records = Vec::new();
    let mut timings = Vec::new();
    for (view, info, seconds) in done {
        timings.push((view.to_owned(), info.rows, seconds));
        records.push(DerivationRecord {
            formula_version: version,
            view_name: view.to_owned(),
            input_watermark: watermark,
            path: path_of(view).0,
            rows: info.rows,
            bytes: info.bytes,
            sha256: info.sha256,
            input_rows,
        });
    }
    store.append_derivations(&records)?;
    Ok(DeriveReport {
        formula_version: version,
        new_formula_set,
        up_to_date: false,
        input_rows,
        views: timings,
        instant_stats,
        elapsed_s: started.elapsed().as_secs_f64(),
    })
}

/// Runs one pass of a derivation on its own named thread of `scope`.
fn spawn_pass<'scope, T: Send + 'scope>(
    scope: &'scope std::thread::Scope<'scope, '_>,
    name: &str,
    pass: impl FnOnce() -> Result<T> + Send + 'scope,
) -> Result<std::thread::ScopedJoinHandle<'scope, Result<T>>> {
    std::thread::Builder::new()
        .name(format!("derive-{name}"))
        .spawn_scoped(scope, pass)
        .map_err(|e| QueryError::Internal(format!("spawning the {name} pass: {e}")))
}

fn join_pass<T>(handle: std::thread::ScopedJoinHandle<'_, Result<T>>) -> Result<T> {
    handle
        .join()
        .map_err(|_| QueryError::Internal("a derive pass panicked".into()))?
}

async fn count(ctx: &SessionContext, table: &str) -> Result<u64> {
    Ok(ctx.table(table).await?.count().await? as u64)
}

/// Streams a query result into one Parquet file.
pub async fn write_df(df: DataFrame, path: &Path) -> Result<FileInfo> {
    let mut stream = df.execute_stream().await?;
    let mut writer = AtomicParquetWriter::create(path, stream.schema())?;
    while let Some(batch) = stream.next().await {
        writer.write(&batch?)?;
    }
    Ok(writer.finish()?)
}

fn downcast<T: 'static>(a: &arrow::array::ArrayRef) -> Result<&T> {
    a.as_any()
        .downcast_ref::<T>()
        .ok_or_else(|| QueryError::Internal(format!("unexpected column type {}", a.data_type())))
}

/// Schema of the `pet` view.
pub fn pet_schema() -> SchemaRef {
    Arc::new(Schema::new(vec![
        Field::new("site", DataType::Utf8, false),
        Field::new("object_a", DataType::Int64, false),
        Field::new("object_b", DataType::Int64, false),
        Field::new("class_a", DataType::Utf8, false),
        Field::new("class_b", DataType::Utf8, false),
        Field::new("pet_s", DataType::Float64, false),
        Field::new("x_m", DataType::Float64, false),
        Field::new("y_m", DataType::Float64, false),
        Field::new("t_a_s", DataType::Float64, false),
        Field::new("t_b_s", DataType::Float64, false),
        Field::new("min_distance_m", DataType::Float64, false),
        Field::new("first_object", DataType::Int64, false),
        Field::new("formula_version", DataType::Int64, false),
    ]))
}

/// PET events as one record batch of [`pet_schema`].
pub fn pet_batch(events: &[PetEvent], version: i64) -> Result<RecordBatch> {
    let f =
        |g: fn(&PetEvent) -> f64| Arc::new(Float64Array::from_iter_values(events.iter().map(g)));
    let i = |g: fn(&PetEvent) -> i64| Arc::new(Int64Array::from_iter_values(events.iter().map(g)));
    let s =
        |g: fn(&PetEvent) -> &str| Arc::new(StringArray::from_iter_values(events.iter().map(g)));
    Ok(RecordBatch::try_new(
        pet_schema(),
        vec![
            s(|e| &e.site),
            i(|e| e.object_a),
            i(|e| e.object_b),
            s(|e| &e.class_a),
            s(|e| &e.class_b),
            f(|e| e.pet_s),
            f(|e| e.x_m),
            f(|e| e.y_m),
            f(|e| e.t_a_s),
            f(|e| e.t_b_s),
            f(|e| e.min_distance_m),
            i(|e| e.first_object),
            Arc::new(Int64Array::from_value(version, events.len())),
        ],
    )?)
}

/// Writes one record batch as one Parquet file of a derived view.
fn write_batch(batch: &RecordBatch, path: &Path) -> Result<FileInfo> {
    let mut writer = AtomicParquetWriter::create_with(path, batch.schema(), &view_file_options())?;
    writer.write(batch)?;
    Ok(writer.finish()?)
}

/// `batch` with its object columns (`object_id`, `object_a`, `object_b`,
/// `first_object`), which hold the derivation's object numbers, turned into the
/// log's ids, and each object's run key appended (`run_key`, `run_key_a`,
/// `run_key_b`): an object is (run_key, object_id) across writers.
fn with_log_object_ids(batch: &RecordBatch, speeds: &SpeedSamples) -> Result<RecordBatch> {
    let schema = batch.schema();
    let mut fields: Vec<Field> = Vec::new();
    let mut columns: Vec<arrow::array::ArrayRef> = Vec::new();
    let mut runs: Vec<(Field, arrow::array::ArrayRef)> = Vec::new();
    for (field, column) in schema.fields().iter().zip(batch.columns()) {
        let run_name = match field.name().as_str() {
            "object_id" => Some("run_key"),
            "object_a" => Some("run_key_a"),
            "object_b" => Some("run_key_b"),
            "first_object" => None,
            _ => {
                fields.push(field.as_ref().clone());
                columns.push(column.clone());
                continue;
            }
        };
        let uids = downcast::<Int64Array>(column)?;
        let ids: Int64Array = uids
            .iter()
            .map(|u| u.map(|u| speeds.log_object_id(u)))
            .collect();
        fields.push(field.as_ref().clone());
        columns.push(Arc::new(ids));
        if let Some(name) = run_name {
            if uids.null_count() > 0 {
                return Err(QueryError::Internal(format!(
                    "{} has NULL objects",
                    field.name()
                )));
            }
            runs.push((
                Field::new(name, run_key_type(), true),
                run_key_column(speeds, uids.values()),
            ));
        }
    }
    for (field, column) in runs {
        fields.push(field);
        columns.push(column);
    }
    let schema = Arc::new(Schema::new_with_metadata(fields, schema.metadata().clone()));
    Ok(RecordBatch::try_new(schema, columns)?)
}
