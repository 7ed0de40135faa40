//! The DuckDB comparison of `crosswatch bench`: the speeds view's SQL, as derive runs
//! it, in DataFusion (crosswatch's session) and in DuckDB (`bench/duckdb_speeds.py`)
//! over the same sealed Parquet segments, both with the same thread count. Both
//! materialise the whole result in memory; the best of `runs` is kept. DuckDB's
//! speeds are checked against crosswatch's to 1e-9, row by row.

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
    pub datafusion_s: f64,
    pub duckdb_s: f64,
    pub duckdb_version: String,
    pub max_abs_speed_diff_mps: f64,
}

impl DuckdbResult {
    /// crosswatch's time over DuckDB's (lower is better; the target is ≤ 1.5).
    pub fn ratio(&self) -> f64 {
        self.datafusion_s / self.duckdb_s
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
    let (rows, datafusion_s) = rt.block_on(async {
        let ctx = crosswatch_query::session::new_context();
        crosswatch_query::session::register_inputs(&ctx, store).await?;
        let mut best = f64::INFINITY;
        let mut rows = 0;
        for _ in 0..runs {
            let t = Instant::now();
            let batches = ctx.sql(&sql).await?.collect().await?;
            best = best.min(t.elapsed().as_secs_f64());
            rows = batches.iter().map(|b| b.num_rows() as u64).sum();
        }
        // For the check (not timed): crosswatch's speeds in a stable order.
        let df = ctx
            .sql(&format!(
                "SELECT object_id, t_s, speed_mps FROM ({sql}) ORDER BY object_id, t_s"
            ))
            .await?;
        crosswatch_query::derive::write_df(df, &sorted).await?;
        anyhow::Ok((rows, best))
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
        datafusion_s,
        duckdb_s,
        duckdb_version: v["duckdb_version"].as_str().unwrap_or("?").to_owned(),
        max_abs_speed_diff_mps: max_diff,
    })
}
