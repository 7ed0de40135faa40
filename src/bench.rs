//! `crosswatch bench`: derive throughput on a generated scene and the log's append
//! rate next to a raw SQLite insert loop, measured in the same run. Prints a table
//! and keeps a JSON record under `bench/results/`. Nothing here is asserted.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result};
use clap::Args;
use crosswatch_schema::{
    FormulaParams, GroundSample, ImportedTrack, NewRun, RoadUserClass, RunKind, SOFTWARE_VERSION,
};
use crosswatch_store::Store;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

#[derive(Args, Debug)]
pub struct BenchArgs {
    /// Positions in the generated scene.
    #[arg(long, default_value_t = 1_000_000)]
    positions: usize,
    /// A small scene (100,000 positions) for a quick look.
    #[arg(long)]
    quick: bool,
    /// Print the result as JSON instead of a table.
    #[arg(long)]
    json: bool,
    /// Where to keep the JSON record of this run.
    #[arg(long, default_value = "bench/results")]
    results: PathBuf,
    /// Seed of the generated scene.
    #[arg(long, default_value_t = 7)]
    seed: u64,
    /// Benchmark video ingest on this video instead (decode-only vs detect vs the full
    /// pipeline at k = 1, 4, 8, and two parallel streams at k = 4).
    #[arg(long)]
    ingest: Option<PathBuf>,
    /// The ONNX detector for the ingest benchmark.
    #[arg(long, env = "CROSSWATCH_MODEL")]
    model: Option<PathBuf>,
    /// ONNX Runtime's shared library for the ingest benchmark.
    #[arg(long, env = "CROSSWATCH_ORT_LIB")]
    ort_lib: Option<PathBuf>,
    /// Frames per ingest measurement.
    #[arg(long, default_value_t = 300)]
    frames: usize,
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

pub fn run(args: &BenchArgs) -> Result<()> {
    if let Some(video) = &args.ingest {
        return crate::bench_ingest::run(
            video,
            args.model.as_deref(),
            args.ort_lib.as_deref(),
            args.frames,
            args.json,
            &args.results,
        );
    }
    let positions = if args.quick { 100_000 } else { args.positions };
    let tracks = generate_scene(positions, 60, args.seed);
    let dir = tempfile_dir()?;

    // Log append through the store's API.
    let mut store = Store::open(&dir.join("store"))?;
    let run = NewRun {
        kind: RunKind::ImportTrajectories,
        site: "bench".into(),
        camera: None,
        source_path: "generated".into(),
        content_sha256: format!("generated-{positions}-{}", args.seed),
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
    let raw_s = raw_sqlite_insert(&dir.join("raw.sqlite"), &tracks)?;

    // Derive every view.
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
    let interactions = report
        .views
        .iter()
        .find(|v| v.0 == "interactions")
        .map_or(0, |v| v.1);
    let brute_pairs = brute_force_pairs(&tracks);

    let result = serde_json::json!({
        "software_version": SOFTWARE_VERSION,
        "unix_time_s": std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH)?.as_secs(),
        "positions": positions,
        "tracks": tracks.len(),
        "log_append_events_per_s": positions as f64 / append_s,
        "raw_sqlite_inserts_per_s": positions as f64 / raw_s,
        "log_append_vs_raw_ratio": raw_s / append_s,
        "seal_rows_per_s": positions as f64 / seal_s,
        "derive_total_s": derive_s,
        "derive_positions_per_s": positions as f64 / derive_s,
        "views": report.views.iter().map(|(v, rows, s)| serde_json::json!({
            "view": v, "rows": rows, "seconds": s, "positions_per_s": positions as f64 / s
        })).collect::<Vec<_>>(),
        "interaction_pairs_found": interactions,
        "brute_force_same_instant_pairs": brute_pairs,
        "pairs_found_vs_brute_force": interactions as f64 / brute_pairs.max(1) as f64,
    });
    std::fs::create_dir_all(&args.results)
        .with_context(|| format!("creating {}", args.results.display()))?;
    let record = args
        .results
        .join(format!("bench-{}.json", result["unix_time_s"]));
    std::fs::write(&record, serde_json::to_string_pretty(&result)?)
        .with_context(|| format!("writing {}", record.display()))?;
    let _ = std::fs::remove_dir_all(&dir);

    if args.json {
        println!("{}", serde_json::to_string_pretty(&result)?);
        return Ok(());
    }
    println!(
        "scene: {positions} positions, {} tracks (seed {})",
        tracks.len(),
        args.seed
    );
    println!("{:<34} {:>14}", "measure", "value");
    let row = |name: &str, v: f64, unit: &str| println!("{name:<34} {v:>14.0} {unit}");
    row(
        "log append (store API)",
        positions as f64 / append_s,
        "events/s",
    );
    row(
        "raw rusqlite insert loop",
        positions as f64 / raw_s,
        "rows/s",
    );
    println!(
        "{:<34} {:>14.2}",
        "  log append / raw (speed ratio)",
        raw_s / append_s
    );
    row("seal to Parquet", positions as f64 / seal_s, "rows/s");
    row(
        "derive, all views",
        positions as f64 / derive_s,
        "positions/s",
    );
    for (v, rows, s) in &report.views {
        println!(
            "  {v:<32} {:>14.0} positions/s  ({rows} rows, {s:.2} s)",
            positions as f64 / s
        );
    }
    println!(
        "{:<34} {:>14} of {} same-instant pairs ({:.4})",
        "interaction pairs kept",
        interactions,
        brute_pairs,
        interactions as f64 / brute_pairs.max(1) as f64
    );
    println!("record: {}", record.display());
    Ok(())
}

fn tempfile_dir() -> Result<PathBuf> {
    let dir = std::env::temp_dir().join(format!("crosswatch-bench-{}", std::process::id()));
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    Ok(dir)
}

fn raw_sqlite_insert(path: &std::path::Path, tracks: &[ImportedTrack]) -> Result<f64> {
    let mut conn = rusqlite::Connection::open(path)?;
    let _: String = conn.query_row("PRAGMA journal_mode = WAL", [], |r| r.get(0))?;
    conn.execute_batch(
        "PRAGMA synchronous = FULL; \
         CREATE TABLE points (point_id INTEGER PRIMARY KEY, object_id INTEGER, t_s REAL, x_m REAL, y_m REAL);",
    )?;
    let t = Instant::now();
    let tx = conn.transaction()?;
    {
        let mut stmt =
            tx.prepare("INSERT INTO points (object_id, t_s, x_m, y_m) VALUES (?1, ?2, ?3, ?4)")?;
        for (k, track) in tracks.iter().enumerate() {
            for p in &track.points {
                stmt.execute(rusqlite::params![k as i64, p.t_s, p.x_m, p.y_m])?;
            }
        }
    }
    tx.commit()?;
    Ok(t.elapsed().as_secs_f64())
}
