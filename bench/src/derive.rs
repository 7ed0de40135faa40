//! `crosswatch-bench derive`: on generated scenes of one or more sizes, the log's append rate
//! next to a raw SQLite insert loop, sealing, and derive per view; the planner query
//! over 30 simulated days cold and hot (`planner.rs`); the speeds view's SQL
//! against DuckDB on the same Parquet (`duckdb.rs`). Prints a table and the
//! ratios and keeps a JSON record under `bench/results/`. Nothing here is asserted.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result};
use clap::Args;
use crosswatch_schema::{
    FormulaParams, GroundSample, ImportedTrack, NewRun, RoadUserClass, RunKind, SOFTWARE_VERSION,
};
use crosswatch_store::Store;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

use crate::record::BUILD_PROFILE;

#[derive(Args, Debug)]
pub struct DeriveBenchArgs {
    /// Positions in the generated scenes: one or more sizes, comma-separated. The
    /// DuckDB comparison runs on the last.
    #[arg(long, value_delimiter = ',', default_values_t = [1_000_000usize, 10_000_000])]
    positions: Vec<usize>,
    /// Positions over 30 simulated days for the planner query.
    #[arg(long, default_value_t = 3_000_000)]
    planner_positions: usize,
    /// Small scenes (100,000 positions; 200,000 for the planner) for a quick look.
    #[arg(long)]
    quick: bool,
    /// The Python with DuckDB and pyarrow (scripts/setup.sh's venv).
    #[arg(long, env = "CROSSWATCH_PYTHON")]
    python: Option<PathBuf>,
    /// The DuckDB side of the speeds comparison.
    #[arg(long, default_value = crate::duckdb::SCRIPT)]
    duckdb_script: PathBuf,
    /// Print the result as JSON instead of a table.
    #[arg(long)]
    json: bool,
    /// Where to keep the JSON record of this run.
    #[arg(long, default_value = "bench/results")]
    results: PathBuf,
    /// Seed of the generated scene.
    #[arg(long, default_value_t = 7)]
    seed: u64,
    /// Keep the generated scenes' stores in this folder (for profiling `crosswatch
    /// derive` on them) instead of a temporary folder that is removed.
    #[arg(long)]
    keep_stores: Option<PathBuf>,
    /// The `crosswatch` binary whose start-up the planner's cold query measures
    /// (default: the one beside this benchmark's binary).
    #[arg(long)]
    crosswatch: Option<PathBuf>,
}

/// A scene of straight-line road users crossing a 120 × 120 m area at 10 Hz,
/// about `concurrent` of them present at any time.
pub fn generate_scene(positions: usize, concurrent: usize, seed: u64) -> Vec<ImportedTrack> {
    const HZ: f64 = 10.0;
    const SAMPLES: usize = 300; // 30 s per track
    let mut rng = StdRng::seed_from_u64(seed);
    let tracks = positions.div_ceil(SAMPLES);
    let span_s = tracks as f64 * SAMPLES as f64 / HZ / concurrent as f64;
    let mut out = Vec::with_capacity(tracks);
    let mut left = positions;
    for k in 0..tracks {
        let class = match rng.random_range(0..10) {
            0..=3 => RoadUserClass::Pedestrian,
            4 => RoadUserClass::Cyclist,
            5..=8 => RoadUserClass::Vehicle,
            _ => RoadUserClass::HeavyVehicle,
        };
        let speed = match class {
            RoadUserClass::Pedestrian => rng.random_range(0.8..1.8),
            RoadUserClass::Cyclist => rng.random_range(3.0..7.0),
            RoadUserClass::Vehicle => rng.random_range(4.0..14.0),
            RoadUserClass::HeavyVehicle => rng.random_range(3.0..10.0),
        };
        let heading: f64 = rng.random_range(0.0..std::f64::consts::TAU);
        let (x0, y0) = (rng.random_range(-60.0..60.0), rng.random_range(-60.0..60.0));
        let t0 = (rng.random_range(0.0..span_s) * HZ).round() / HZ;
        let n = SAMPLES.min(left);
        left -= n;
        let points = (0..n)
            .map(|i| {
                let dt = i as f64 / HZ;
                GroundSample {
                    t_s: 1_700_000_000.0 + t0 + dt,
                    x_m: x0 + speed * heading.cos() * dt,
                    y_m: y0 + speed * heading.sin() * dt,
                }
            })
            .collect();
        out.push(ImportedTrack {
            source_track_id: k.to_string(),
            class,
            points,
        });
    }
    out
}

/// Same-instant pairs of a scene: what a brute-force interaction search examines.
fn brute_force_pairs(tracks: &[ImportedTrack]) -> u64 {
    let mut per_instant: std::collections::HashMap<i64, u64> = std::collections::HashMap::new();
    for t in tracks {
        for p in &t.points {
            *per_instant
                .entry((p.t_s * 1000.0).round() as i64)
                .or_default() += 1;
        }
    }
    per_instant
        .values()
        .map(|n| n * n.saturating_sub(1) / 2)
        .sum()
}

/// One scene size's figures.
struct SizeResult {
    positions: usize,
    tracks: usize,
    append_s: f64,
    raw_s: f64,
    seal_s: f64,
    derive_s: f64,
    report: crosswatch_query::DeriveReport,
    brute_pairs: u64,
}

impl SizeResult {
    fn json(&self) -> serde_json::Value {
        let n = self.positions as f64;
        let interactions = self.view_rows("interactions");
        let stats = self.report.instant_stats.unwrap_or_default();
        serde_json::json!({
            "positions": self.positions,
            "tracks": self.tracks,
            "log_append_events_per_s": n / self.append_s,
            "raw_sqlite_inserts_per_s": n / self.raw_s,
            "log_append_vs_raw_ratio": self.raw_s / self.append_s,
            "seal_rows_per_s": n / self.seal_s,
            "derive_total_s": self.derive_s,
            "derive_positions_per_s": n / self.derive_s,
            "views": self.report.views.iter().map(|(v, rows, s)| serde_json::json!({
                "view": v, "rows": rows, "seconds": s, "positions_per_s": n / s
            })).collect::<Vec<_>>(),
            "interaction_pairs_found": interactions,
            "brute_force_same_instant_pairs": self.brute_pairs,
            "pairs_found_vs_brute_force": interactions as f64 / self.brute_pairs.max(1) as f64,
            "instant_pairs_examined": stats.pairs_examined,
            "instant_pairs_examined_vs_brute_force":
                stats.pairs_examined as f64 / self.brute_pairs.max(1) as f64,
        })
    }

    fn view_rows(&self, view: &str) -> u64 {
        self.report
            .views
            .iter()
            .find(|v| v.0 == view)
            .map_or(0, |v| v.1)
    }
}

/// Writes every file system's dirty pages out (`sync`), so that a measured step
/// does not pay for the writeback of the steps before it. Best effort.
fn flush_filesystems() {
    let _ = std::process::Command::new("sync").status();
}

/// Generates a scene of `positions`, appends it through the log and a raw loop,
/// seals and derives it. The store stays in `dir` for the comparisons.
fn measure_size(dir: &Path, positions: usize, seed: u64) -> Result<(SizeResult, Store)> {
    let tracks = generate_scene(positions, 60, seed);
    let mut store = Store::open(&dir.join("store"))?;
    let run = NewRun {
        kind: RunKind::ImportTrajectories,
        site: "bench".into(),
        camera: None,
        source_path: "generated".into(),
        content_sha256: format!("generated-{positions}-{seed}"),
        params_json: "{}".into(),
        software_version: SOFTWARE_VERSION.into(),
    };
    let t = Instant::now();
    store.append_trajectory_import(&run, &tracks)?;
    let append_s = t.elapsed().as_secs_f64();
    let t = Instant::now();
    store.seal()?;
    let seal_s = t.elapsed().as_secs_f64();

    // The same rows through a bare rusqlite loop: one transaction, one prepared insert.
    let raw_s = crosswatch_store::raw_sqlite_insert_loop(
        &dir.join("raw.sqlite"),
        tracks.iter().enumerate().flat_map(|(k, track)| {
            track
                .points
                .iter()
                .map(move |p| (k as i64, p.t_s, p.x_m, p.y_m))
        }),
    )?
    .as_secs_f64();
    let _ = std::fs::remove_file(dir.join("raw.sqlite"));
    let brute_pairs = brute_force_pairs(&tracks);
    let n_tracks = tracks.len();
    drop(tracks);

    // Derive every view, once the writes above are on disk: their writeback would
    // otherwise compete with derive for the disk and the cores.
    flush_filesystems();
    let t = Instant::now();
    let report = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()?
        .block_on(crosswatch_query::derive(
            &mut store,
            &FormulaParams::default(),
            &mut |_| {},
        ))?;
    let derive_s = t.elapsed().as_secs_f64();
    Ok((
        SizeResult {
            positions,
            tracks: n_tracks,
            append_s,
            raw_s,
            seal_s,
            derive_s,
            report,
            brute_pairs,
        },
        store,
    ))
}

pub fn run(args: &DeriveBenchArgs) -> Result<()> {
    let sizes = if args.quick {
        vec![100_000]
    } else {
        args.positions.clone()
    };
    let planner_positions = if args.quick {
        200_000
    } else {
        args.planner_positions
    };
    let crosswatch = match &args.crosswatch {
        Some(path) => path.clone(),
        None => std::env::current_exe()
            .context("finding this benchmark's binary")?
            .with_file_name("crosswatch"),
    };
    let load_before = crate::record::load_average();
    let dir = match &args.keep_stores {
        Some(d) => {
            std::fs::create_dir_all(d).with_context(|| format!("creating {}", d.display()))?;
            d.clone()
        }
        None => tempfile_dir()?,
    };
    let mut results = Vec::new();
    let mut duckdb = None;
    for (k, &positions) in sizes.iter().enumerate() {
        let size_dir = dir.join(format!("scene-{positions}"));
        std::fs::create_dir_all(&size_dir)
            .with_context(|| format!("creating {}", size_dir.display()))?;
        let (result, store) = measure_size(&size_dir, positions, args.seed)?;
        // The engines' comparison on the largest scene.
        if k + 1 == sizes.len() {
            duckdb = match &args.python {
                Some(python) => Some(crate::duckdb::run(
                    &store,
                    &size_dir,
                    python,
                    &args.duckdb_script,
                    if args.quick { 3 } else { 2 },
                )?),
                None => {
                    eprintln!(
                        "bench: no Python (set CROSSWATCH_PYTHON or --python): no DuckDB comparison"
                    );
                    None
                }
            };
        }
        drop(store);
        if args.keep_stores.is_none() {
            let _ = std::fs::remove_dir_all(&size_dir);
        }
        results.push(result);
    }
    let planner = crate::planner::run(&crosswatch, &dir, planner_positions, 30, args.seed)?;
    let load_after = crate::record::load_average();
    if args.keep_stores.is_none() {
        let _ = std::fs::remove_dir_all(&dir);
    }

    let headline = results.last().context("no scene size")?;
    let mut result = headline.json();
    let fields = result.as_object_mut().context("a JSON object")?;
    let extra = serde_json::json!({
        "software_version": SOFTWARE_VERSION,
        "build_profile": BUILD_PROFILE,
        "peak_rss_mib": crate::record::peak_rss_mib(),
        "unix_time_s": crate::record::unix_time_s()?,
        "cores": std::thread::available_parallelism().map_or(0, |n| n.get()),
        "load_average_before": load_before,
        "load_average_after": load_after,
        "sizes": results.iter().map(SizeResult::json).collect::<Vec<_>>(),
        "planner": {
            "sql": crate::planner::PLANNER_SQL,
            "positions": planner.positions,
            "days": planner.days,
            "segments": planner.segments,
            "result_rows": planner.result_rows,
            "cold_new_process_s": planner.cold_process_s,
            "cold_new_session_s": planner.cold_session_s,
            "hot_s": planner.hot_s,
            "hot_median_s": planner.hot_median_s(),
        },
        "duckdb": duckdb.as_ref().map(|d| serde_json::json!({
            "duckdb_version": d.duckdb_version,
            "threads": d.threads,
            "positions": headline.positions,
            "rows": d.rows,
            "crosswatch_speeds_pass_s": d.crosswatch_s,
            "datafusion_speeds_sql_s": d.datafusion_sql_s,
            "duckdb_speeds_sql_s": d.duckdb_s,
            "crosswatch_vs_duckdb_time_ratio": d.ratio(),
            "max_abs_speed_diff_mps": d.max_abs_speed_diff_mps,
        })),
    });
    for (k, v) in extra.as_object().context("a JSON object")? {
        fields.insert(k.clone(), v.clone());
    }
    let record = crate::record::write(&args.results, "bench", &result)?;

    if args.json {
        println!("{}", serde_json::to_string_pretty(&result)?);
        return Ok(());
    }
    for r in &results {
        print_size(r, args.seed);
    }
    println!(
        "planner query (counts per class and hour, {} positions over {} days, {} segments, {} rows):",
        planner.positions, planner.days, planner.segments, planner.result_rows
    );
    println!(
        "  {:<32} {:>14.3} s",
        "cold, new process", planner.cold_process_s
    );
    println!(
        "  {:<32} {:>14.3} s",
        "cold, new session", planner.cold_session_s
    );
    println!(
        "  {:<32} {:>14.3} s",
        "hot, same session (median of 5)",
        planner.hot_median_s()
    );
    if let Some(d) = &duckdb {
        println!(
            "speeds view, {} rows, {} threads each (same Parquet, same result to 1e-9):",
            d.rows, d.threads
        );
        println!(
            "  {:<32} {:>14.3} s",
            "crosswatch (derive's pass)", d.crosswatch_s
        );
        println!(
            "  {:<32} {:>14.3} s",
            "DataFusion, the view's SQL", d.datafusion_sql_s
        );
        println!(
            "  {:<32} {:>14.3} s",
            format!("DuckDB {}", d.duckdb_version),
            d.duckdb_s
        );
        println!(
            "  {:<32} {:>14.2}   (target <= 1.5)",
            "crosswatch / DuckDB (time)",
            d.ratio()
        );
    }
    if let (Some(b), Some(a)) = (load_before, load_after) {
        println!(
            "load average before {:.1} {:.1} {:.1}, after {:.1} {:.1} {:.1}",
            b[0], b[1], b[2], a[0], a[1], a[2]
        );
    }
    println!("record: {}", record.display());
    Ok(())
}

fn print_size(r: &SizeResult, seed: u64) {
    let n = r.positions as f64;
    println!(
        "scene: {} positions, {} tracks (seed {seed}), {BUILD_PROFILE} build",
        r.positions, r.tracks
    );
    println!("{:<34} {:>14}", "measure", "value");
    let row = |name: &str, v: f64, unit: &str| println!("{name:<34} {v:>14.0} {unit}");
    row("log append (store API)", n / r.append_s, "events/s");
    row("raw rusqlite insert loop", n / r.raw_s, "rows/s");
    println!(
        "{:<34} {:>14.2}",
        "  log append / raw (speed ratio)",
        r.raw_s / r.append_s
    );
    row("seal to Parquet", n / r.seal_s, "rows/s");
    println!(
        "{:<34} {:>14.0} positions/s  ({:.2} s)",
        "derive, all views",
        n / r.derive_s,
        r.derive_s
    );
    for (v, rows, s) in &r.report.views {
        let note = match v.as_str() {
            "interactions" => "  (one pass with risk)",
            "risk" => "  (written by the interactions pass)",
            _ => "",
        };
        if v == "risk" {
            // Its time is in the interactions pass: a throughput would be meaningless.
            println!(
                "  {v:<32} {:>14} positions/s  ({rows} rows, {s:.2} s){note}",
                "—"
            );
        } else {
            println!(
                "  {v:<32} {:>14.0} positions/s  ({rows} rows, {s:.2} s){note}",
                n / s
            );
        }
    }
    let interactions = r.view_rows("interactions");
    let stats = r.report.instant_stats.unwrap_or_default();
    println!(
        "{:<34} {:>14} of {} same-instant pairs ({:.4})",
        "interaction pairs kept",
        interactions,
        r.brute_pairs,
        interactions as f64 / r.brute_pairs.max(1) as f64
    );
    println!(
        "{:<34} {:>14} of {} ({:.4}; eq 5.6 sums over all of them)",
        "  pairs examined (risk's d)",
        stats.pairs_examined,
        r.brute_pairs,
        stats.pairs_examined as f64 / r.brute_pairs.max(1) as f64
    );
}

pub fn tempfile_dir() -> Result<PathBuf> {
    let dir = std::env::temp_dir().join(format!("crosswatch-bench-{}", std::process::id()));
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    Ok(dir)
}
