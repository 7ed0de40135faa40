//! Materialising every derived view for one formula version into Parquet, one
//! (site, UTC day) partition at a time ([`crate::partition`]).
//!
//! A derivation reads only the sealed record (never video). Each partition writes
//! its views' files atomically, then its manifest (the commit point,
//! [`crosswatch_store::derived`]): a crash leaves the partition as it was, every
//! view of it or none.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;
use std::sync::Arc;
use std::time::Instant;

use arrow::array::{Array, Float64Array, Int64Array, RecordBatch, StringArray};
use arrow::datatypes::{DataType, Field, Schema, SchemaRef};
use crosswatch_geometry::SiteGeometry;
use crosswatch_schema::{FormulaParams, layout};
use crosswatch_store::{
    AtomicParquetWriter, Dataset, DerivedFile, DerivedPartition, FileInfo, Store,
};
use datafusion::prelude::{DataFrame, SessionContext};
use futures::StreamExt;

use crate::movements;
use crate::partition::{
    DAY_S, DatasetIndex, Extent, InputFile, Owned, ReadWindow, RunDays, fingerprint, manifests_of,
    margin_s, read_window, window_files,
};
use crate::pet::{PetEvent, observed_pet};
use crate::risk::InstantStats;
use crate::samples::{
    SpeedSamples, run_key_column, run_key_type, source_track_column, view_file_options,
};
use crate::session::{new_context, register_segments};
use crate::views::{self, TRACK_DAYS, ViewKind, float_literal, view_names};
use crate::{QueryError, Result};

/// What a derivation did.
#[derive(Debug, Clone)]
pub struct DeriveReport {
    pub formula_version: i64,
    /// The formula set was new to the log.
    pub new_formula_set: bool,
    /// Every partition of this version was already derived from the current inputs.
    pub up_to_date: bool,
    /// (site, date) partitions of the version, derived now, and already up to date.
    pub partitions: usize,
    pub partitions_derived: Vec<(String, String)>,
    pub partitions_up_to_date: usize,
    /// `track_days` days derived now.
    pub track_days_derived: usize,
    /// Positions read by the partitions derived now (a position in a margin is read
    /// by each partition that needs it).
    pub input_rows: u64,
    /// (view, rows, seconds), summed over the partitions derived now. The passes
    /// after the speeds run at once, so their seconds overlap; `speeds`' are
    /// computing and writing them. `interactions` and `risk` are one pass
    /// ([`crate::risk`]): both entries carry its time.
    pub views: Vec<(String, u64, f64)>,
    /// What the per-instant passes examined (None when nothing was derived).
    pub instant_stats: Option<InstantStats>,
    pub elapsed_s: f64,
}

/// How a derivation runs.
#[derive(Debug, Clone, Default)]
pub struct DeriveOptions {
    /// Partitions derived at once, each on cores / jobs threads (0 or 1: one at a
    /// time on every core). Peak memory grows with it: about `jobs` × the largest
    /// partition (`docs/derive.md`).
    pub jobs: usize,
    /// Only these (site, date) partitions (empty: every one). A partition task of a
    /// cluster job: the formula set must already be in the log (`plan_only` puts
    /// it there), which is only read.
    pub only: Vec<(String, String)>,
    /// Append the formula set and bring `track_days` up to date, then only report
    /// which partitions are stale (`partitions_derived` lists them; nothing else is
    /// written).
    pub plan_only: bool,
    /// Every partition reads the whole store instead of its window: the reference
    /// the windows are tested equal to (slow; the files are the same, the manifests
    /// record the whole store as read).
    pub read_everything: bool,
}

/// Derives every view for `params` (appending the formula set if it is new).
/// `progress` is told each partition as it starts. No site geometry: the site
/// views ([`ViewKind::Site`]) are not derived.
pub async fn derive(
    store: &mut Store,
    params: &FormulaParams,
    progress: &mut dyn FnMut(&str),
) -> Result<DeriveReport> {
    derive_with_site(store, params, None, progress).await
}

/// [`derive`], and with a site geometry also the site views ([`ViewKind::Site`]:
/// movements, TMC, conflicts, …). The geometry is an input of the formula set: its
/// sha256 is stored as `site_geometry_sha256` in the set (replacing any value
/// `params` had), so a changed polygon is a new formula version. A set that names
/// a geometry cannot be derived without one.
pub async fn derive_with_site(
    store: &mut Store,
    params: &FormulaParams,
    site: Option<&SiteGeometry>,
    progress: &mut dyn FnMut(&str),
) -> Result<DeriveReport> {
    derive_partitions(store, params, site, &DeriveOptions::default(), progress).await
}

/// The formula set as derived: with the site geometry's hash, refused when the set
/// names a geometry and none is given.
fn with_site(params: &FormulaParams, site: Option<&SiteGeometry>) -> Result<FormulaParams> {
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
    Ok(params)
}

/// Partitioned derivation ([`crate::partition`]): brings every day's `track_days`
/// up to date, then derives each (site, date) partition of the formula version
/// that is missing or stale, and touches no other file. Each partition is written
/// as its files, then its manifest (the commit point); the files a re-derived
/// partition no longer names are removed after.
pub async fn derive_partitions(
    store: &mut Store,
    params: &FormulaParams,
    site: Option<&SiteGeometry>,
    options: &DeriveOptions,
    progress: &mut dyn FnMut(&str),
) -> Result<DeriveReport> {
    let started = Instant::now();
    let params = with_site(params, site)?;
    let (version, new_formula_set) = if options.only.is_empty() {
        store.append_formula_set(&params)?
    } else {
        // A partition task only reads the log.
        let sha = params.sha256();
        let version = store
            .formula_sets()?
            .into_iter()
            .find(|(_, p)| p.sha256() == sha)
            .map(|(v, _)| v)
            .ok_or_else(|| {
                QueryError::Request(
                    "this formula set is not in the log yet: run `crosswatch derive --plan` (with the same --set and --site) first".into(),
                )
            })?;
        (version, false)
    };
    let index = DatasetIndex::load(store)?;
    let dir = store.dir().to_path_buf();
    let dataset = store.dataset().clone();
    let mut keys: Vec<(String, i64)> = index.partitions();
    if !options.only.is_empty() {
        let mut wanted = Vec::new();
        for (s, d) in &options.only {
            let day = layout::parse_date_days(d).ok_or_else(|| {
                QueryError::Request(format!(
                    "--partition {s}:{d}: {d} is not a date (YYYY-MM-DD)"
                ))
            })?;
            if !keys.iter().any(|k| k.0 == *s && k.1 == day) {
                return Err(QueryError::Request(format!(
                    "--partition {s}:{d}: the dataset has no positions of site {s} on {d}"
                )));
            }
            wanted.push((s.clone(), day));
        }
        keys = wanted;
    }
    let threads_total = std::thread::available_parallelism().map_or(2, |n| n.get());

    // 1. `track_days` of every day of the sites concerned.
    let sites: BTreeSet<String> = keys.iter().map(|k| k.0.clone()).collect();
    let mut track_days_derived = 0;
    let mut extents: BTreeMap<String, (Vec<Extent>, RunDays)> = BTreeMap::new();
    for site_name in &sites {
        let mut files = Vec::new();
        for day in index.days(site_name) {
            let (p, derived) =
                ensure_track_days(&dir, &dataset, &index, site_name, day, threads_total).await?;
            track_days_derived += usize::from(derived);
            files.extend(p.files.iter().map(|f| dir.join(&f.path)));
        }
        extents.insert(site_name.clone(), read_extents(&files).await?);
    }

    // 2. Which partitions are stale.
    let margin = margin_s(&params, site.is_some());
    let params_sha = params.sha256();
    let mut stale: Vec<PartitionTask> = Vec::new();
    let mut up_to_date = 0;
    let views = derived_views(site.is_some());
    for (site_name, day) in &keys {
        let (users, run_days) = &extents[site_name];
        let window = if options.read_everything {
            ReadWindow {
                from_s: f64::MIN,
                to_s: f64::MAX,
                days: index.days(site_name),
            }
        } else {
            read_window(*day, margin, users, &index.days(site_name))
        };
        let files = window_files(&index, site_name, &window, run_days);
        let inputs_sha256 = fingerprint(Some(&params_sha), site_name, *day, &window, &files);
        let date = layout::date_of_days(*day);
        let manifest = layout::derived_partition_manifest_path(version, site_name, &date);
        let current = crosswatch_store::read_derived_partition(&dir, &manifest)?;
        // Up to date: the same inputs, and every view this version of crosswatch
        // derives (a partition derived before a view was added gets it).
        if current.as_ref().is_some_and(|p| {
            p.inputs_sha256 == inputs_sha256
                && views.iter().all(|v| p.files.iter().any(|f| f.view == *v))
        }) {
            up_to_date += 1;
            continue;
        }
        let files = files.iter().map(|f| (*f).clone()).collect();
        stale.push(PartitionTask {
            site: site_name.clone(),
            day: *day,
            date,
            window,
            files,
            inputs_sha256,
            previous: current,
        });
    }
    let mut report = DeriveReport {
        formula_version: version,
        new_formula_set,
        up_to_date: stale.is_empty(),
        partitions: keys.len(),
        partitions_derived: stale
            .iter()
            .map(|t| (t.site.clone(), t.date.clone()))
            .collect(),
        partitions_up_to_date: up_to_date,
        track_days_derived,
        input_rows: 0,
        views: Vec::new(),
        instant_stats: None,
        elapsed_s: 0.0,
    };
    if options.plan_only || stale.is_empty() {
        report.elapsed_s = started.elapsed().as_secs_f64();
        return Ok(report);
    }

    // 3. The stale partitions, `jobs` at once.
    let jobs = options.jobs.clamp(1, stale.len());
    let threads = (threads_total / jobs).max(1);
    let context = TaskContext {
        dir: &dir,
        dataset: &dataset,
        index: &index,
        params: &params,
        version,
        site,
        threads,
    };
    let total = stale.len();
    let mut done: Vec<PartitionOutcome> = Vec::new();
    if jobs == 1 {
        for (k, task) in stale.iter().enumerate() {
            progress(&format!("{} {} ({}/{total})", task.site, task.date, k + 1));
            done.push(derive_partition(&context, task).await?);
        }
    } else {
        let next = std::sync::atomic::AtomicUsize::new(0);
        let (tx, rx) = std::sync::mpsc::channel::<(usize, Result<PartitionOutcome>)>();
        let results = std::thread::scope(|scope| -> Result<Vec<PartitionOutcome>> {
            for j in 0..jobs {
                let (tx, next, context, stale) = (tx.clone(), &next, &context, &stale);
                std::thread::Builder::new()
                    .name(format!("derive-job-{j}"))
                    .spawn_scoped(scope, move || {
                        let runtime = match tokio::runtime::Builder::new_multi_thread()
                            .worker_threads(context.threads)
                            .enable_all()
                            .build()
                        {
                            Ok(r) => r,
                            Err(e) => {
                                let _ = tx.send((
                                    usize::MAX,
                                    Err(QueryError::Internal(format!("a tokio runtime: {e}"))),
                                ));
                                return;
                            }
                        };
                        loop {
                            let k = next.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
                            let Some(task) = stale.get(k) else { return };
                            let outcome = runtime.block_on(derive_partition(context, task));
                            let failed = outcome.is_err();
                            if tx.send((k, outcome)).is_err() || failed {
                                return;
                            }
                        }
                    })
                    .map_err(|e| QueryError::Internal(format!("spawning a derive job: {e}")))?;
            }
            drop(tx);
            let mut out = Vec::new();
            let mut first_error = None;
            for (k, outcome) in rx {
                match outcome {
                    Ok(o) => {
                        if let Some(t) = stale.get(k) {
                            progress(&format!(
                                "{} {} ({}/{total})",
                                t.site,
                                t.date,
                                out.len() + 1
                            ));
                        }
                        out.push(o);
                    }
                    Err(e) => {
                        // Stop handing out partitions; the others finish theirs.
                        next.store(usize::MAX / 2, std::sync::atomic::Ordering::SeqCst);
                        first_error.get_or_insert(e);
                    }
                }
            }
            match first_error {
                Some(e) => Err(e),
                None => Ok(out),
            }
        })?;
        done = results;
    }
    let mut views: Vec<(String, u64, f64)> = Vec::new();
    let mut stats = InstantStats::default();
    for o in &done {
        report.input_rows += o.input_rows;
        stats.pairs_examined += o.stats.pairs_examined;
        stats.interactions += o.stats.interactions;
        stats.risk_rows += o.stats.risk_rows;
        for (view, rows, seconds) in &o.views {
            match views.iter_mut().find(|v| v.0 == *view) {
                Some(v) => {
                    v.1 += rows;
                    v.2 += seconds;
                }
                None => views.push((view.clone(), *rows, *seconds)),
            }
        }
    }
    report.views = views;
    report.instant_stats = Some(stats);
    report.elapsed_s = started.elapsed().as_secs_f64();
    Ok(report)
}

/// What every partition task of one derivation shares.
struct TaskContext<'a> {
    dir: &'a Path,
    dataset: &'a Dataset,
    index: &'a DatasetIndex,
    params: &'a FormulaParams,
    version: i64,
    site: Option<&'a SiteGeometry>,
    /// Threads of one partition's passes.
    threads: usize,
}

/// One stale partition.
struct PartitionTask {
    site: String,
    day: i64,
    date: String,
    window: ReadWindow,
    /// The segment files it reads ([`window_files`]).
    files: Vec<InputFile>,
    inputs_sha256: String,
    /// Its manifest before (its files are removed once the new one is published).
    previous: Option<DerivedPartition>,
}

/// What one partition task did.
struct PartitionOutcome {
    input_rows: u64,
    views: Vec<(String, u64, f64)>,
    stats: InstantStats,
}

fn session_context(threads: usize) -> SessionContext {
    let ctx = new_context();
    let config = ctx.copied_config().with_target_partitions(threads.max(1));
    let fresh = SessionContext::new_with_config(config);
    crate::udf::register(&fresh);
    fresh
}

/// Registers `files` and a view `partition_positions` of the positions of `site`
/// with from_s ≤ t_s ≤ to_s.
async fn register_window(
    ctx: &SessionContext,
    dataset: &Dataset,
    index: &DatasetIndex,
    site: &str,
    window: &ReadWindow,
    files: &[&InputFile],
) -> Result<()> {
    let files: Vec<(String, crosswatch_store::ManifestFile)> = files
        .iter()
        .map(|f| (f.table.clone(), f.file.clone()))
        .collect();
    register_segments(ctx, dataset, &files, &index.fused_camera_runs).await?;
    layout::validate_site_name(site).map_err(|e| QueryError::Request(e.to_string()))?;
    ctx.sql(&format!(
        "CREATE VIEW partition_positions AS SELECT * FROM positions \
         WHERE site = '{site}' AND t_s >= {} AND t_s <= {}",
        float_literal(window.from_s),
        float_literal(window.to_s)
    ))
    .await?;
    Ok(())
}

/// The views a partition holds: the formula views, then the site views when derived
/// with a site geometry.
fn derived_views(with_site: bool) -> Vec<&'static str> {
    let mut views = view_names(ViewKind::Formula);
    if with_site {
        views.extend(view_names(ViewKind::Site));
    }
    views
}

/// Brings one day's `track_days` up to date: derived when missing or stale.
/// Returns its partition and whether it was derived now.
async fn ensure_track_days(
    dir: &Path,
    dataset: &Dataset,
    index: &DatasetIndex,
    site: &str,
    day: i64,
    threads: usize,
) -> Result<(DerivedPartition, bool)> {
    let date = layout::date_of_days(day);
    let window = ReadWindow {
        from_s: f64::MIN,
        to_s: f64::MAX,
        days: [day].into_iter().collect(),
    };
    let files = index.files_of(site, &window.days);
    let inputs_sha256 = fingerprint(None, site, day, &window, &files);
    let manifest = layout::track_days_manifest_path(site, &date);
    let previous = crosswatch_store::read_derived_partition(dir, &manifest)?;
    if let Some(p) = &previous
        && p.inputs_sha256 == inputs_sha256
    {
        return Ok((p.clone(), false));
    }
    let ctx = session_context(threads);
    register_window(&ctx, dataset, index, site, &window, &files).await?;
    let df = ctx
        .sql(&format!(
            "SELECT site, '{date}' AS date, coalesce(run_key, '') AS run_key, object_id, \
                    min(class) AS class, min(t_s) AS first_t_s, max(t_s) AS last_t_s, \
                    count(*) AS samples \
             FROM partition_positions GROUP BY site, coalesce(run_key, ''), object_id \
             ORDER BY run_key, object_id"
        ))
        .await?;
    let relative = layout::track_days_path(site, &date, &inputs_sha256);
    let info = write_df(df, &dir.join(&relative)).await?;
    let partition = DerivedPartition {
        format: crosswatch_store::derived::DERIVED_MANIFEST_FORMAT,
        formula_version: None,
        params_sha256: None,
        site: site.to_owned(),
        date,
        read_from_s: day as f64 * DAY_S,
        read_to_s: (day + 1) as f64 * DAY_S,
        read_dates: window
            .days
            .iter()
            .map(|&d| layout::date_of_days(d))
            .collect(),
        input_manifests: manifests_of(&files),
        inputs_sha256,
        input_rows: info.rows,
        files: vec![DerivedFile {
            view: TRACK_DAYS.to_owned(),
            path: relative,
            rows: info.rows,
            bytes: info.bytes,
            sha256: info.sha256,
        }],
        software_version: env!("CARGO_PKG_VERSION").to_owned(),
    };
    crosswatch_store::publish_derived_partition(dir, &partition)?;
    remove_superseded(dir, previous.as_ref(), &partition)?;
    Ok((partition, true))
}

/// Every road user's extent over the whole store, and each run's on each day, from
/// the `track_days` files.
async fn read_extents(files: &[std::path::PathBuf]) -> Result<(Vec<Extent>, RunDays)> {
    if files.is_empty() {
        return Ok(Default::default());
    }
    let ctx = new_context();
    let paths: Vec<String> = files
        .iter()
        .map(|p| p.to_string_lossy().into_owned())
        .collect();
    let schema = crate::session::parquet_schema(&files[0])?;
    crate::session::register_files(&ctx, TRACK_DAYS, &paths, schema).await?;
    let batches = ctx
        .sql(&format!(
            "SELECT min(first_t_s) AS first_t_s, max(last_t_s) AS last_t_s FROM {TRACK_DAYS} \
             GROUP BY run_key, object_id"
        ))
        .await?
        .collect()
        .await?;
    let mut out = Vec::new();
    for b in &batches {
        let first = downcast::<Float64Array>(b.column(0))?;
        let last = downcast::<Float64Array>(b.column(1))?;
        for k in 0..b.num_rows() {
            out.push(Extent {
                first_t_s: first.value(k),
                last_t_s: last.value(k),
            });
        }
    }
    let batches = ctx
        .sql(&format!(
            "SELECT run_key, date, min(first_t_s) AS first_t_s, max(last_t_s) AS last_t_s \
             FROM {TRACK_DAYS} GROUP BY run_key, date"
        ))
        .await?
        .collect()
        .await?;
    let mut runs = RunDays::new();
    for b in &batches {
        let run = b.column(0);
        let date = b.column(1);
        let first = downcast::<Float64Array>(b.column(2))?;
        let last = downcast::<Float64Array>(b.column(3))?;
        for k in 0..b.num_rows() {
            let text = |a: &arrow::array::ArrayRef| {
                arrow::util::display::array_value_to_string(a, k)
                    .map_err(|e| QueryError::Internal(format!("track_days: {e}")))
            };
            let date = text(date)?;
            let day = layout::parse_date_days(&date)
                .ok_or_else(|| QueryError::Internal(format!("track_days: date {date:?}")))?;
            runs.insert(
                (text(run)?, day),
                Extent {
                    first_t_s: first.value(k),
                    last_t_s: last.value(k),
                },
            );
        }
    }
    Ok((out, runs))
}

/// Removes the files `previous` named that `now` does not (a re-derived
/// partition's old files). A query that listed them before may fail to read them:
/// it is asked again.
fn remove_superseded(
    dir: &Path,
    previous: Option<&DerivedPartition>,
    now: &DerivedPartition,
) -> Result<()> {
    let Some(previous) = previous else {
        return Ok(());
    };
    for f in &previous.files {
        if now.files.iter().any(|n| n.path == f.path) {
            continue;
        }
        let path = dir.join(&f.path);
        match std::fs::remove_file(&path) {
            Ok(()) => {}
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(source) => return Err(QueryError::Io { path, source }),
        }
    }
    Ok(())
}

/// Keeps the rows of `batch` whose instant (`column`, Float64 or Int64 seconds)
/// `owned` holds.
fn keep_owned(batch: &RecordBatch, column: &str, owned: &Owned) -> Result<RecordBatch> {
    let c = batch
        .column_by_name(column)
        .ok_or_else(|| QueryError::Internal(format!("no column {column}")))?;
    let keep: arrow::array::BooleanArray =
        if let Some(f) = c.as_any().downcast_ref::<Float64Array>() {
            f.iter()
                .map(|v| Some(v.is_some_and(|t| owned.contains_s(t))))
                .collect()
        } else {
            let i = downcast::<Int64Array>(c)?;
            i.iter()
                .map(|v| Some(v.is_some_and(|t| owned.contains_s(t as f64))))
                .collect()
        };
    Ok(arrow::compute::filter_record_batch(batch, &keep)?)
}

/// Derives one partition: reads its window, computes every view over it, keeps the
/// rows the day owns, writes the files, then publishes the manifest.
async fn derive_partition(cx: &TaskContext<'_>, task: &PartitionTask) -> Result<PartitionOutcome> {
    let (params, version, threads) = (cx.params, cx.version, cx.threads);
    let owned = Owned::day(task.day);
    let date = task.date.as_str();
    let ctx = session_context(threads);
    let inputs: Vec<&InputFile> = task.files.iter().collect();
    register_window(
        &ctx,
        cx.dataset,
        cx.index,
        &task.site,
        &task.window,
        &inputs,
    )
    .await?;
    let input_rows = count(&ctx, "partition_positions").await?;
    let formula_views = view_names(ViewKind::Formula);
    let all_views = derived_views(cx.site.is_some());
    let path_of = |view: &str| {
        let relative =
            layout::derived_partition_path(view, version, &task.site, date, &task.inputs_sha256);
        let path = cx.dir.join(&relative);
        (relative, path)
    };
    // The speeds (every position read), computed first and reused by every later
    // pass. Inside the passes objects are the derivation's own numbers (unique
    // across writers, see `SpeedSamples`); the files carry the log's ids and run keys.
    let t0 = Instant::now();
    let mut speeds =
        crate::speeds::compute_speeds(&ctx, "partition_positions", params.speed.window_s).await?;
    speeds.restrict_to(&owned);
    let speeds_compute_s = t0.elapsed().as_secs_f64();
    // The counts file keeps the SQL formulation's schema (planned, not run).
    let counts_schema = Arc::new(
        ctx.sql(&views::counts_sql(params, version))
            .await?
            .schema()
            .as_arrow()
            .clone(),
    );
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
                        &crate::grid::occupancy_grid(s, params.grid.cell_m, version, date)?,
                        &path_of("occupancy_grid").1,
                    )
                })
            })?;
            let counts_file = spawn_pass(scope, "counts", || {
                timed(&|| {
                    let all = crate::counts::counts(
                        s,
                        params.counts.interval_s,
                        version,
                        counts_schema.clone(),
                    )?;
                    write_batch(
                        &keep_owned(&all, "interval_start_s", &owned)?,
                        &path_of("counts").1,
                    )
                })
            })?;
            let pet = spawn_pass(scope, "pet", || {
                let t0 = Instant::now();
                let trajs = s.trajectories();
                let events = observed_pet(&trajs, &params.pet, &params.footprint, threads);
                let owned_events: Vec<PetEvent> = events
                    .iter()
                    .filter(|e| owned.contains_s(e.t_a_s.min(e.t_b_s)))
                    .cloned()
                    .collect();
                let batch = pet_batch(&owned_events, version)?;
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
    let (instants, interactions_s) = risk_result;
    let crate::risk::InstantsOutput {
        interactions: interactions_info,
        risk: risk_info,
        stats,
        samples: conflict_samples,
        mut encounters,
        levels,
    } = instants;
    let t0 = Instant::now();
    let risk_levels_info =
        write_batch(&levels.batch(s, version, date)?, &path_of("risk_levels").1)?;
    let risk_levels_s = t0.elapsed().as_secs_f64();
    let t0 = Instant::now();
    crate::encounters::attach_observed_pet(
        &mut encounters,
        &pet_events,
        &s.sites,
        params.pet.max_s,
    );
    let encounters_info = write_batch(
        &with_log_object_ids(
            &crate::encounters::encounters_batch(&encounters, s, &owned, version)?,
            s,
        )?,
        &path_of("encounters").1,
    )?;
    drop(encounters);
    let encounters_s = t0.elapsed().as_secs_f64();
    let mut done: Vec<(&str, FileInfo, f64)> = vec![
        ("speeds", speeds_file.0, speeds_compute_s + speeds_file.1),
        ("interactions", interactions_info, interactions_s),
        ("pet", pet_info, pet_s),
        ("risk", risk_info, interactions_s),
        ("risk_levels", risk_levels_info, risk_levels_s),
        ("encounters", encounters_info, encounters_s),
        ("occupancy_grid", grid_file.0, grid_file.1),
        ("counts", counts_file.0, counts_file.1),
    ];
    debug_assert!(done.iter().map(|d| d.0).eq(formula_views.iter().copied()));

    // The site views, from the trajectories, conflicts and PET events above.
    if let Some(geometry) = cx.site {
        let t0 = Instant::now();
        let views = movements::site_views(
            geometry,
            &trajectories,
            &conflict_samples,
            &pet_events,
            params,
            &owned,
            date,
        );
        for &view in &all_views[formula_views.len()..] {
            let info = write_batch(
                &with_log_object_ids(&views.batch(view, version)?, s)?,
                &path_of(view).1,
            )?;
            done.push((view, info, t0.elapsed().as_secs_f64()));
        }
    }
    let mut files = Vec::new();
    let mut timings = Vec::new();
    for (view, info, seconds) in done {
        timings.push((view.to_owned(), info.rows, seconds));
        files.push(DerivedFile {
            view: view.to_owned(),
            path: path_of(view).0,
            rows: info.rows,
            bytes: info.bytes,
            sha256: info.sha256,
        });
    }
    let partition = DerivedPartition {
        format: crosswatch_store::derived::DERIVED_MANIFEST_FORMAT,
        formula_version: Some(version),
        params_sha256: Some(params.sha256()),
        site: task.site.clone(),
        date: task.date.clone(),
        read_from_s: task.window.from_s,
        read_to_s: task.window.to_s,
        read_dates: task
            .window
            .days
            .iter()
            .map(|&d| layout::date_of_days(d))
            .collect(),
        input_manifests: manifests_of(&inputs),
        inputs_sha256: task.inputs_sha256.clone(),
        input_rows,
        files,
        software_version: env!("CARGO_PKG_VERSION").to_owned(),
    };
    crosswatch_store::publish_derived_partition(cx.dir, &partition)?;
    remove_superseded(cx.dir, task.previous.as_ref(), &partition)?;
    drop((speeds, trajectories, pet_events, conflict_samples));
    // Each partition's peak starts from the working set, not the previous one's leftovers.
    crosswatch_store::memory::return_freed_memory();
    Ok(PartitionOutcome {
        input_rows,
        views: timings,
        stats,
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
/// log's ids, and each object's run key and source track id appended (`run_key`,
/// `run_key_a`, `run_key_b`, then `source_track_id`, `source_track_id_a`,
/// `source_track_id_b`): an object is (run_key, object_id) across writers.
fn with_log_object_ids(batch: &RecordBatch, speeds: &SpeedSamples) -> Result<RecordBatch> {
    let schema = batch.schema();
    let mut fields: Vec<Field> = Vec::new();
    let mut columns: Vec<arrow::array::ArrayRef> = Vec::new();
    let mut runs: Vec<(Field, arrow::array::ArrayRef)> = Vec::new();
    let mut tracks: Vec<(Field, arrow::array::ArrayRef)> = Vec::new();
    for (field, column) in schema.fields().iter().zip(batch.columns()) {
        let suffix = match field.name().as_str() {
            "object_id" => Some(""),
            "object_a" => Some("_a"),
            "object_b" => Some("_b"),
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
        if let Some(suffix) = suffix {
            if uids.null_count() > 0 {
                return Err(QueryError::Internal(format!(
                    "{} has NULL objects",
                    field.name()
                )));
            }
            runs.push((
                Field::new(format!("run_key{suffix}"), run_key_type(), true),
                run_key_column(speeds, uids.values()),
            ));
            tracks.push((
                Field::new(format!("source_track_id{suffix}"), run_key_type(), true),
                source_track_column(speeds, uids.values()),
            ));
        }
    }
    for (field, column) in runs.into_iter().chain(tracks) {
        fields.push(field);
        columns.push(column);
    }
    let schema = Arc::new(Schema::new_with_metadata(fields, schema.metadata().clone()));
    Ok(RecordBatch::try_new(schema, columns)?)
}
