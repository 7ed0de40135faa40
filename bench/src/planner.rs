//! The planner query of `crosswatch-bench derive`: counts per class and hour over 30
//! simulated days, cold (a new `crosswatch query` process; and a new session in this
//! process) and hot (the same session, repeated).

use std::path::Path;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use crosswatch_schema::{
    GroundSample, ImportedTrack, NewRun, RoadUserClass, RunKind, SOFTWARE_VERSION,
};
use crosswatch_store::Store;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

/// 2023-11-15 00:00 UTC, a Wednesday.
const FIRST_DAY_S: f64 = 1_699_920_000.0;
const DAY_S: f64 = 86_400.0;

/// The planner's SQL: users and observations per class and UTC hour.
pub const PLANNER_SQL: &str = "SELECT class, CAST(floor(t_s / 3600.0) AS BIGINT) * 3600 AS hour_start_s, \
     count(DISTINCT object_id) AS users, count(*) AS observations \
     FROM positions GROUP BY class, hour_start_s ORDER BY hour_start_s, class";

/// Relative traffic at `hour` (0–24) of a weekday: morning and evening peaks, a
/// midday shoulder and quiet nights (weekends: 60 %, no morning peak).
fn diurnal(hour: f64, weekend: bool) -> f64 {
    let bump = |centre: f64, width: f64| (-((hour - centre) / width).powi(2)).exp();
    if weekend {
        0.6 * (0.08 + 0.7 * bump(13.0, 3.0) + 0.4 * bump(18.0, 2.0))
    } else {
        0.08 + bump(8.0, 1.2) + 0.5 * bump(12.5, 2.0) + 0.9 * bump(17.25, 1.5)
    }
}

/// Straight-line road users (30 s at 10 Hz) whose start times follow the diurnal
/// profile over `days` days.
pub fn generate_days(positions: usize, days: u32, seed: u64) -> Vec<ImportedTrack> {
    const HZ: f64 = 10.0;
    const SAMPLES: usize = 300;
    let mut rng = StdRng::seed_from_u64(seed);
    let mut left = positions;
    let mut out = Vec::new();
    let mut k = 0usize;
    while left > 0 {
        let day = rng.random_range(0..days);
        let weekend = matches!(day % 7, 3 | 4); // day 0 is a Wednesday
        let hour = rng.random_range(0.0..24.0);
        if rng.random_range(0.0..2.0) > diurnal(hour, weekend) {
            continue; // rejection sampling of the start time
        }
        let class = RoadUserClass::ALL[match rng.random_range(0..10) {
            0..=3 => 0,
            4 => 1,
            5..=8 => 2,
            _ => 3,
        }];
        let speed = rng.random_range(1.0..12.0);
        let heading: f64 = rng.random_range(0.0..std::f64::consts::TAU);
        let (x0, y0) = (rng.random_range(-60.0..60.0), rng.random_range(-60.0..60.0));
        let t0 = FIRST_DAY_S + day as f64 * DAY_S + (hour * 3600.0 * HZ).round() / HZ;
        let n = SAMPLES.min(left);
        left -= n;
        out.push(ImportedTrack {
            source_track_id: k.to_string(),
            class,
            points: (0..n)
                .map(|i| {
                    let dt = i as f64 / HZ;
                    GroundSample {
                        t_s: t0 + dt,
                        x_m: x0 + speed * heading.cos() * dt,
                        y_m: y0 + speed * heading.sin() * dt,
                    }
                })
                .collect(),
        });
        k += 1;
    }
    out
}

/// The planner figures.
pub struct PlannerResult {
    pub positions: usize,
    pub days: u32,
    pub segments: usize,
    pub result_rows: usize,
    pub cold_process_s: f64,
    pub cold_session_s: f64,
    pub hot_s: Vec<f64>,
}

impl PlannerResult {
    pub fn hot_median_s(&self) -> f64 {
        let mut v = self.hot_s.clone();
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    }
}

pub fn run(
    crosswatch: &Path,
    dir: &Path,
    positions: usize,
    days: u32,
    seed: u64,
) -> Result<PlannerResult> {
    let tracks = generate_days(positions, days, seed);
    let store_dir = dir.join("planner-store");
    let mut store = Store::open(&store_dir)?;
    let run = NewRun {
        kind: RunKind::ImportTrajectories,
        site: "bench".into(),
        camera: None,
        source_path: "generated-days".into(),
        content_sha256: format!("generated-days-{positions}-{days}-{seed}"),
        params_json: "{}".into(),
        software_version: SOFTWARE_VERSION.into(),
    };
    store.append_trajectory_import(&run, &tracks)?;
    drop(tracks);
    store.seal()?;
    let segments = store.segments("trajectory_points")?.len();

    // Cold: a new process runs the query once (start-up, store open, registration,
    // Parquet footers, the query).
    let t = Instant::now();
    let out = std::process::Command::new(crosswatch)
        .arg("--store")
        .arg(&store_dir)
        .args(["query", "--format", "csv", PLANNER_SQL])
        .output()
        .with_context(|| format!("running {}", crosswatch.display()))?;
    let cold_process_s = t.elapsed().as_secs_f64();
    if !out.status.success() {
        bail!(
            "the planner query failed: {}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    // Lines of CSV after the header.
    let process_rows = out
        .stdout
        .iter()
        .filter(|&&b| b == b'\n')
        .count()
        .saturating_sub(1);

    // Cold in this process: a new session, its first query. Hot: the same again.
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()?;
    let (cold_session_s, result_rows, hot_s) = rt.block_on(async {
        let t = Instant::now();
        let session = crosswatch_query::open(&store, None).await?;
        let batches = crosswatch_query::run_sql(&session.ctx, PLANNER_SQL).await?;
        let cold = t.elapsed().as_secs_f64();
        let rows: usize = batches.iter().map(|b| b.num_rows()).sum();
        let mut hot = Vec::new();
        for _ in 0..5 {
            let t = Instant::now();
            let b = crosswatch_query::run_sql(&session.ctx, PLANNER_SQL).await?;
            hot.push(t.elapsed().as_secs_f64());
            anyhow::ensure!(b.iter().map(|b| b.num_rows()).sum::<usize>() == rows);
        }
        anyhow::Ok((cold, rows, hot))
    })?;
    if process_rows != result_rows {
        bail!("the planner query gave {process_rows} rows in a new process, {result_rows} here");
    }
    Ok(PlannerResult {
        positions,
        days,
        segments,
        result_rows,
        cold_process_s,
        cold_session_s,
        hot_s,
    })
}
