//! The DuckDB comparison of `crosswatch-bench derive`: the speeds view over the same sealed
//! Parquet segments, both with the same thread count, computed three ways: as
//! derive computes it (the sorted Rust pass of `crosswatch_query::speeds`, read from
//! Parquet through DataFusion), as SQL in DataFusion (`views::speeds_sql`, the
//! reference formulation), and as the same SQL in DuckDB (`bench/duckdb_speeds.py`).
//! Each materialises the whole result in memory (Arrow batches / a temp table); the
//! best of `runs` is kept. DuckDB's speeds are checked against crosswatch's to 1e-9,
//! row by row. The target ratio is derive's pass against DuckDB.

use std::path::Path;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use crosswatch_schema::FormulaParams;
use crosswatch_store::Store;

/// The DuckDB script, next to the bench results.
pub const SCRIPT: &str = "bench/duckdb_speeds.py";

pub struct DuckdbResult {
    pub rows: u64,
    pub threads: usize,
    /// Derive's speeds pass.
    pub crosswatch_s: f64,
    /// The SQL formulation in DataFusion.
    pub datafusion_sql_s: f64,
    pub duckdb_s: f64,
    pub duckdb_version: String,
    pub max_abs_speed_diff_mps: f64,
}

impl DuckdbResult {
    /// crosswatch's time over DuckDB's (lower is better; the target is ≤ 1.5).
    pub fn ratio(&self) -> f64 {
        self.crosswatch_s / self.duckdb_s
    }
}

pub fn run(
    store: &Store,
    dir: &Path,
    python: &Path,
    script: &Path,
    runs: usize,
) -> Result<DuckdbResult> {
    // crosswatch's session uses one partition per core; DuckDB gets as many threads.
    let threads = std::thread::available_parallelism().map_or(2, |n| n.get());
    let sql = crosswatch_query::views::speeds_sql(&FormulaParams::default(), 1);
    let dataset_dir = store
        .dataset()
        .local_dir()
        .context("the DuckDB comparison needs the dataset in a local folder")?
        .to_path_buf();
    let files: Vec<String> = store
        .segments("trajectory_points")?
        .iter()
        .map(|s| dataset_dir.join(&s.path).to_string_lossy().into_owned())
        .collect();
    let sorted = dir.join("datafusion-speeds-sorted.parquet");

    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(threads)
        .enable_all()
        .build()?;
    let window_s = FormulaParams::default().speed.window_s;
    let (rows, crosswatch_s, datafusion_sql_s) = rt.block_on(async {
        let ctx = crosswatch_query::session::new_context();
        crosswatch_query::session::register_inputs(&ctx, store).await?;
        let (mut best_pass, mut best_sql) = (f64::INFINITY, f64::INFINITY);
        let mut last = None;
        for _ in 0..runs {
            let t = Instant::now();
            let speeds =
                crosswatch_query::speeds::compute_speeds(&ctx, "positions", window_s).await?;
            let batch = crosswatch_query::speeds::speeds_batch(&speeds, 0..speeds.len(), 1)?;
            best_pass = best_pass.min(t.elapsed().as_secs_f64());
            drop(speeds);
            let rows = batch.num_rows() as u64;
            last = Some(batch);

            let t = Instant::now();
            let batches = ctx.sql(&sql).await?.collect().await?;
            best_sql = best_sql.min(t.elapsed().as_secs_f64());
            let sql_rows: u64 = batches.iter().map(|b| b.num_rows() as u64).sum();
            if sql_rows != rows {
                bail!("the speeds pass gives {rows} rows, the SQL {sql_rows}");
            }
        }
        // The pass's output is sorted by (site, object_id, t_s): what DuckDB checks against.
        let batch = last.context("at least one run")?;
        let rows = batch.num_rows() as u64;
        let projected = batch.project(&[1, 3, 8])?;
        let mut w = crosswatch_store::AtomicParquetWriter::create(&sorted, projected.schema())?;
        w.write(&projected)?;
        w.finish()?;
        anyhow::Ok((rows, best_pass, best_sql))
    })?;

    let request = dir.join("duckdb-request.json");
    std::fs::write(
        &request,
        serde_json::to_string(&serde_json::json!({
            "files": files,
            "sql": sql,
            "threads": threads,
            "runs": runs,
            "datafusion_sorted": sorted,
        }))?,
    )
    .with_context(|| format!("writing {}", request.display()))?;
    let out = std::process::Command::new(python)
        .arg(script)
        .arg(&request)
        .output()
        .with_context(|| format!("running {} {}", python.display(), script.display()))?;
    if !out.status.success() {
        bail!(
            "{} failed: {}",
            script.display(),
            String::from_utf8_lossy(&out.stderr)
        );
    }
    let v: serde_json::Value = serde_json::from_slice(&out.stdout)
        .with_context(|| format!("reading the output of {}", script.display()))?;
    let duck_rows = v["rows"].as_u64().unwrap_or(0);
    if duck_rows != rows || v["same_rows_and_keys"] != true || v["same_nulls"] != true {
        bail!("DuckDB and crosswatch disagree on the speeds ({rows} vs {duck_rows} rows): {v}");
    }
    let max_diff = v["max_abs_speed_diff_mps"]
        .as_f64()
        .unwrap_or(f64::INFINITY);
    if max_diff > 1e-9 {
        bail!("DuckDB's speeds differ from crosswatch's by up to {max_diff} m/s");
    }
    let duckdb_s = v["seconds"]
        .as_array()
        .map(|a| {
            a.iter()
                .filter_map(|x| x.as_f64())
                .fold(f64::INFINITY, f64::min)
        })
        .unwrap_or(f64::INFINITY);
    Ok(DuckdbResult {
        rows,
        threads,
        crosswatch_s,
        datafusion_sql_s,
        duckdb_s,
        duckdb_version: v["duckdb_version"].as_str().unwrap_or("?").to_owned(),
        max_abs_speed_diff_mps: max_diff,
    })
}
