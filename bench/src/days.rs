//! `crosswatch-bench days`: partitioned derivation over a long store. A generated
//! busy four-leg junction, imported day by day; a full derive of a short store and
//! of a long one (wall time against linear, peak RSS of the `crosswatch derive`
//! process), one day added and derived (which partitions were written, every other
//! file untouched), a formula change, planner queries over the whole period cold and
//! hot, and bytes per position of the log, the segments and the derived files.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::{Instant, SystemTime};

use anyhow::{Context, Result, bail};
use clap::Args;
use crosswatch_schema::{GroundSample, ImportedTrack, NewRun, RoadUserClass, RunKind};
use crosswatch_store::Store;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

use crate::record::BUILD_PROFILE;

#[derive(Args, Debug)]
pub struct DaysBenchArgs {
    /// Days of the long store (one more is added after its derive).
    #[arg(long, default_value_t = 30)]
    days: u32,
    /// Days of the short store whose derive the long one is compared with.
    #[arg(long, default_value_t = 3)]
    short_days: u32,
    /// Road users a day (about 350 positions each at 10 Hz: 7 M positions a day).
    #[arg(long, default_value_t = 20_000)]
    users_per_day: usize,
    /// Small stores (3 and 6 days of 2,000 users) for a quick look.
    #[arg(long)]
    quick: bool,
    /// Print the result as JSON instead of a table.
    #[arg(long)]
    json: bool,
    /// Where to keep the JSON record of this run.
    #[arg(long, default_value = "bench/results")]
    results: PathBuf,
    #[arg(long, default_value_t = 7)]
    seed: u64,
    /// Keep the stores here instead of a temporary folder that is removed.
    #[arg(long)]
    keep_stores: Option<PathBuf>,
    /// The `crosswatch` binary (default: the one beside this benchmark's binary).
    #[arg(long)]
    crosswatch: Option<PathBuf>,
}

/// The four-leg junction: legs 150 m long, a 20 × 20 m box, a crosswalk across each
/// leg's mouth.
pub const SITE_TOML: &str = r#"
site = "junction"

[[zones]]
name = "south leg"
kind = "approach"
approach = "S"
polygon = [[-10.0, -150.0], [10.0, -150.0], [10.0, -10.0], [-10.0, -10.0]]

[[zones]]
name = "east leg"
kind = "approach"
approach = "E"
polygon = [[10.0, -10.0], [150.0, -10.0], [150.0, 10.0], [10.0, 10.0]]

[[zones]]
name = "north leg"
kind = "approach"
approach = "N"
polygon = [[-10.0, 10.0], [10.0, 10.0], [10.0, 150.0], [-10.0, 150.0]]

[[zones]]
name = "west leg"
kind = "approach"
approach = "W"
polygon = [[-150.0, -10.0], [-10.0, -10.0], [-10.0, 10.0], [-150.0, 10.0]]

[[zones]]
name = "box"
kind = "conflict_area"
polygon = [[-10.0, -10.0], [10.0, -10.0], [10.0, 10.0], [-10.0, 10.0]]

[[zones]]
name = "crosswalk S"
kind = "crosswalk"
polygon = [[-10.0, -14.0], [10.0, -14.0], [10.0, -10.0], [-10.0, -10.0]]

[[zones]]
name = "crosswalk N"
kind = "crosswalk"
polygon = [[-10.0, 10.0], [10.0, 10.0], [10.0, 14.0], [-10.0, 14.0]]
"#;

/// Unix time of day 0: 2025-01-06T00:00:00Z (a Monday).
const DAY0_S: f64 = 20_094.0 * 86_400.0;

/// One day's users: vehicles, heavy vehicles and cyclists on the twelve movements,
/// pedestrians over the crosswalks and along the legs; arrivals over the day with
/// morning and evening peaks, so users cross midnight too.
pub fn generate_day(day: u32, users: usize, seed: u64) -> Vec<ImportedTrack> {
    const HZ: f64 = 10.0;
    let mut rng = StdRng::seed_from_u64(seed ^ (u64::from(day) << 32));
    let start = DAY0_S + f64::from(day) * 86_400.0;
    // Inbound and outbound lanes of each leg (x or y = ±3 m), out to 150 m.
    let leg_in = |leg: usize| -> [(f64, f64); 2] {
        match leg {
            0 => [(3.0, -150.0), (3.0, -10.0)],   // S, northbound
            1 => [(150.0, 3.0), (10.0, 3.0)],     // E, westbound
            2 => [(-3.0, 150.0), (-3.0, 10.0)],   // N, southbound
            _ => [(-150.0, -3.0), (-10.0, -3.0)], // W, eastbound
        }
    };
    let leg_out = |leg: usize| -> [(f64, f64); 2] {
        match leg {
            0 => [(-3.0, -10.0), (-3.0, -150.0)],
            1 => [(10.0, -3.0), (150.0, -3.0)],
            2 => [(3.0, 10.0), (3.0, 150.0)],
            _ => [(-10.0, 3.0), (-150.0, 3.0)],
        }
    };
    let mut out = Vec::with_capacity(users);
    for k in 0..users {
        // Arrival: 40 % over the day, 30 % around 08:00, 30 % around 17:30.
        let hour: f64 = match rng.random_range(0..10) {
            0..=3 => rng.random_range(0.0..24.0),
            4..=6 => 8.0 + 1.5 * normal(&mut rng),
            _ => 17.5 + 1.5 * normal(&mut rng),
        };
        let t0 = start + (hour.rem_euclid(24.0) * 3600.0 * HZ).round() / HZ;
        let roll = rng.random_range(0..100);
        let (class, speed, path): (RoadUserClass, f64, Vec<(f64, f64)>) = if roll < 20 {
            let speed = rng.random_range(1.0..1.8);
            let path = if rng.random_bool(0.5) {
                let y = if rng.random_bool(0.5) { -12.0 } else { 12.0 };
                let (a, b) = if rng.random_bool(0.5) {
                    (-13.0, 13.0)
                } else {
                    (13.0, -13.0)
                };
                vec![(a, y), (b, y)]
            } else {
                // Along a leg's footpath, 12 m beside it.
                let x = if rng.random_bool(0.5) { -12.0 } else { 12.0 };
                let (a, b) = if rng.random_bool(0.5) {
                    (-50.0, 50.0)
                } else {
                    (50.0, -50.0)
                };
                vec![(x, a), (x, b)]
            };
            (RoadUserClass::Pedestrian, speed, path)
        } else {
            let (class, speed) = match roll {
                20..=29 => (RoadUserClass::Cyclist, rng.random_range(4.0..7.0)),
                30..=37 => (RoadUserClass::HeavyVehicle, rng.random_range(6.0..10.0)),
                _ => (RoadUserClass::Vehicle, rng.random_range(8.0..14.0)),
            };
            let from = rng.random_range(0..4);
            let to = (from + rng.random_range(1..4)) % 4;
            let [a, b] = leg_in(from);
            let [c, d] = leg_out(to);
            (class, speed, vec![a, b, c, d])
        };
        let mut points = Vec::new();
        let mut t = t0;
        for w in path.windows(2) {
            let (a, b) = (w[0], w[1]);
            let len = ((b.0 - a.0).powi(2) + (b.1 - a.1).powi(2)).sqrt();
            let steps = (len / speed * HZ).round().max(1.0) as usize;
            for s in 0..steps {
                let f = s as f64 / steps as f64;
                points.push(GroundSample {
                    t_s: t,
                    x_m: a.0 + f * (b.0 - a.0),
                    y_m: a.1 + f * (b.1 - a.1),
                });
                t = t0 + points.len() as f64 / HZ;
            }
        }
        out.push(ImportedTrack {
            source_track_id: format!("{day}-{k}"),
            class,
            points,
        });
    }
    out
}

/// A standard normal deviate (Box–Muller).
fn normal(rng: &mut StdRng) -> f64 {
    let u: f64 = rng.random_range(f64::EPSILON..1.0);
    let v: f64 = rng.random_range(0.0..1.0);
    (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
}

/// Imports one generated day as its own run and seals it. Returns its positions.
pub(crate) fn import_day(store: &mut Store, day: u32, users: usize, seed: u64) -> Result<u64> {
    let tracks = generate_day(day, users, seed);
    let positions: usize = tracks.iter().map(|t| t.points.len()).sum();
    let run = NewRun {
        kind: RunKind::ImportTrajectories,
        site: "junction".into(),
        camera: None,
        source_path: format!("generated-day-{day}"),
        content_sha256: format!("generated-day-{day}-{users}-{seed}"),
        params_json: "{}".into(),
        software_version: crosswatch_schema::SOFTWARE_VERSION.into(),
    };
    store.append_trajectory_import(&run, &tracks)?;
    drop(tracks);
    store.seal()?;
    Ok(positions as u64)
}

/// One `crosswatch derive` process: its wall time, peak RSS and output.
struct DeriveRun {
    wall_s: f64,
    peak_rss_mib: f64,
    stdout: String,
}

/// Runs `crosswatch --store STORE derive ARGS` and measures it: wall time, and the
/// peak RSS of the process (`wait4`'s ru_maxrss).
fn run_derive(crosswatch: &Path, store: &Path, args: &[&str]) -> Result<DeriveRun> {
    use std::os::unix::process::ExitStatusExt;
    let t = Instant::now();
    let child = std::process::Command::new(crosswatch)
        .arg("--store")
        .arg(store)
        .arg("derive")
        .args(args)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .with_context(|| format!("running {}", crosswatch.display()))?;
    let mut child = child;
    let pid = child.id() as libc::pid_t;
    let read = |pipe: Option<Box<dyn std::io::Read + Send>>| {
        std::thread::spawn(move || {
            let mut bytes = Vec::new();
            if let Some(mut p) = pipe {
                let _ = p.read_to_end(&mut bytes);
            }
            bytes
        })
    };
    let stdout = read(child.stdout.take().map(|p| Box::new(p) as _));
    let stderr = read(child.stderr.take().map(|p| Box::new(p) as _));
    let mut status = 0;
    // SAFETY: an all-zero rusage is a valid value to be overwritten.
    let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
    // SAFETY: wait4 on our own child, with valid pointers to locals. The child is
    // reaped here: `child` is not waited for again.
    let waited = unsafe { libc::wait4(pid, &mut status, 0, &mut usage) };
    let wall_s = t.elapsed().as_secs_f64();
    if waited != pid {
        bail!(
            "waiting for crosswatch derive: {}",
            std::io::Error::last_os_error()
        );
    }
    drop(child);
    let stdout = stdout.join().unwrap_or_default();
    let stderr = stderr.join().unwrap_or_default();
    let exit = std::process::ExitStatus::from_raw(status);
    if !exit.success() {
        bail!(
            "crosswatch derive {args:?} failed: {}",
            String::from_utf8_lossy(&stderr)
        );
    }
    Ok(DeriveRun {
        wall_s,
        peak_rss_mib: usage.ru_maxrss as f64 / 1024.0,
        stdout: String::from_utf8_lossy(&stdout).into_owned(),
    })
}

/// Every file under `dir` with its size and modification time.
fn files_under(dir: &Path) -> Result<BTreeMap<String, (u64, SystemTime)>> {
    let mut out = BTreeMap::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        let entries = match std::fs::read_dir(&d) {
            Ok(e) => e,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => continue,
            Err(e) => return Err(e).with_context(|| format!("listing {}", d.display())),
        };
        for e in entries {
            let e = e?;
            let meta = e.metadata()?;
            if meta.is_dir() {
                stack.push(e.path());
            } else {
                let rel = e.path().strip_prefix(dir)?.display().to_string();
                out.insert(rel, (meta.len(), meta.modified()?));
            }
        }
    }
    Ok(out)
}

fn bytes_under(dir: &Path) -> Result<u64> {
    Ok(files_under(dir)?.values().map(|v| v.0).sum())
}

/// The planner's queries over the whole period.
const PLANNER_QUERIES: [(&str, &str); 5] = [
    (
        "counts_per_class_per_hour",
        "SELECT class, CAST(floor(interval_start_s / 3600) * 3600 AS BIGINT) AS hour_s, \
         sum(users) AS users FROM counts GROUP BY class, CAST(floor(interval_start_s / 3600) * 3600 AS BIGINT) \
         ORDER BY hour_s, class",
    ),
    (
        "tmc_per_day",
        "SELECT floor(interval_start_s / 86400) AS day, approach, sum(\"left\") AS left_turns, \
         sum(through) AS through, sum(\"right\") AS right_turns FROM tmc \
         GROUP BY floor(interval_start_s / 86400), approach ORDER BY day, approach",
    ),
    (
        "conflicts_by_type_and_severity_per_week",
        "SELECT floor((t_s - 345600) / 604800) AS week, type, severity, count(*) AS conflicts \
         FROM conflicts GROUP BY floor((t_s - 345600) / 604800), type, severity ORDER BY week, type, severity",
    ),
    (
        "encounters_by_level_per_week",
        "SELECT floor((first_t_s - 345600) / 604800) AS week, level, count(*) AS encounters \
         FROM encounters GROUP BY floor((first_t_s - 345600) / 604800), level ORDER BY week, level",
    ),
    (
        "encounters_by_classes_and_hour_of_week",
        "SELECT class_a, class_b, floor((first_t_s - 345600) % 604800 / 3600) AS hour_of_week, \
         count(*) AS encounters, min(min_ttc_s) AS min_ttc_s FROM encounters \
         GROUP BY class_a, class_b, floor((first_t_s - 345600) % 604800 / 3600) \
         ORDER BY class_a, class_b, hour_of_week",
    ),
];

/// Times each planner query cold (a new `crosswatch query` process) and hot (the
/// median of five in one session).
fn planner(crosswatch: &Path, store_dir: &Path) -> Result<Vec<serde_json::Value>> {
    let store = Store::open(store_dir)?;
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()?;
    let mut out = Vec::new();
    for (name, sql) in PLANNER_QUERIES {
        let t = Instant::now();
        let o = std::process::Command::new(crosswatch)
            .arg("--store")
            .arg(store_dir)
            .args(["query", "--format", "csv", sql])
            .output()?;
        let cold_s = t.elapsed().as_secs_f64();
        if !o.status.success() {
            bail!("{name}: {}", String::from_utf8_lossy(&o.stderr));
        }
        let (rows, mut hot) = rt.block_on(async {
            let session = crosswatch_query::open(&store, None).await?;
            let first = crosswatch_query::run_sql(&session.ctx, sql).await?;
            let rows: usize = first.iter().map(|b| b.num_rows()).sum();
            let mut hot = Vec::new();
            for _ in 0..5 {
                let t = Instant::now();
                crosswatch_query::run_sql(&session.ctx, sql).await?;
                hot.push(t.elapsed().as_secs_f64());
            }
            anyhow::Ok((rows, hot))
        })?;
        hot.sort_by(f64::total_cmp);
        out.push(serde_json::json!({
            "query": name, "sql": sql, "rows": rows,
            "cold_new_process_s": cold_s, "hot_median_s": hot[hot.len() / 2],
        }));
    }
    Ok(out)
}

pub fn run(args: &DaysBenchArgs) -> Result<()> {
    let (days, short_days, users) = if args.quick {
        (6, 3, 2_000)
    } else {
        (args.days, args.short_days, args.users_per_day)
    };
    if short_days == 0 || days <= short_days {
        bail!("--days ({days}) must be more than --short-days ({short_days}) > 0");
    }
    let crosswatch = match &args.crosswatch {
        Some(p) => p.clone(),
        None => std::env::current_exe()?.with_file_name("crosswatch"),
    };
    let dir = match &args.keep_stores {
        Some(d) => {
            std::fs::create_dir_all(d)?;
            d.clone()
        }
        None => crate::derive::tempfile_dir()?,
    };
    let site = dir.join("junction.toml");
    std::fs::write(&site, SITE_TOML)?;
    let site_arg = site.display().to_string();
    let with_site = ["--site", site_arg.as_str()];
    let load_before = crate::record::load_average();

    // The short store, derived whole.
    let short_dir = dir.join("short");
    let mut short_positions = 0;
    {
        let mut store = Store::open(&short_dir)?;
        for day in 0..short_days {
            short_positions += import_day(&mut store, day, users, args.seed)?;
        }
    }
    eprintln!("days bench: {short_days} days, {short_positions} positions: deriving");
    let short = run_derive(&crosswatch, &short_dir, &with_site)?;
    if args.keep_stores.is_none() {
        let _ = std::fs::remove_dir_all(&short_dir);
    }

    // The long store, imported day by day, then derived whole.
    let long_dir = dir.join("long");
    let mut long_positions = 0;
    let t = Instant::now();
    {
        let mut store = Store::open(&long_dir)?;
        for day in 0..days {
            long_positions += import_day(&mut store, day, users, args.seed)?;
            eprintln!("days bench: imported day {}/{days}", day + 1);
        }
    }
    let import_s = t.elapsed().as_secs_f64();
    eprintln!("days bench: {days} days, {long_positions} positions: deriving");
    let long = run_derive(&crosswatch, &long_dir, &with_site)?;
    let derived_dir = long_dir.join("derived");
    let bytes = serde_json::json!({
        "log": std::fs::metadata(long_dir.join("log.sqlite"))?.len()
            + std::fs::metadata(long_dir.join("log.sqlite-wal")).map_or(0, |m| m.len()),
        "segments": bytes_under(&long_dir.join("segments"))?,
        "derived": bytes_under(&derived_dir)?,
    });
    let per_position = |k: &str| bytes[k].as_u64().unwrap_or(0) as f64 / long_positions as f64;
    let bytes_per_position = serde_json::json!({
        "log": per_position("log"),
        "segments": per_position("segments"),
        "derived": per_position("derived"),
        "total": per_position("log") + per_position("segments") + per_position("derived"),
    });

    // One day more.
    let before = files_under(&derived_dir)?;
    let added_positions = {
        let mut store = Store::open(&long_dir)?;
        import_day(&mut store, days, users, args.seed)?
    };
    let added = run_derive(&crosswatch, &long_dir, &with_site)?;
    let after = files_under(&derived_dir)?;
    let new_day = crosswatch_schema::layout::date_of_days(20_094 + i64::from(days));
    let last_day = crosswatch_schema::layout::date_of_days(20_094 + i64::from(days) - 1);
    let (mut untouched, mut rewritten, mut removed) = (0u64, Vec::new(), 0u64);
    for (path, meta) in &before {
        match after.get(path) {
            Some(m) if m == meta => untouched += 1,
            Some(_) => rewritten.push(path.clone()),
            None => removed += 1,
        }
    }
    let written: Vec<&String> = after
        .keys()
        .filter(|p| before.get(*p) != after.get(*p))
        .collect();
    let written_days: std::collections::BTreeSet<String> = written
        .iter()
        .filter_map(|p| {
            p.split('/')
                .find_map(|c| c.strip_prefix("date="))
                .map(str::to_owned)
                .or_else(|| {
                    p.rsplit('/')
                        .next()
                        .and_then(|n| n.strip_suffix(".json"))
                        .map(str::to_owned)
                })
        })
        .collect();

    // A formula change: every partition of the new version; the old stays.
    let changed = run_derive(
        &crosswatch,
        &long_dir,
        &["--site", site_arg.as_str(), "--set", "risk.theta_s=0.7"],
    )?;
    let planner = planner(&crosswatch, &long_dir)?;
    let load_after = crate::record::load_average();
    if args.keep_stores.is_none() {
        let _ = std::fs::remove_dir_all(&dir);
    }

    let linear_s = short.wall_s * f64::from(days) / f64::from(short_days);
    let one_day_s = long.wall_s / f64::from(days);
    let record = serde_json::json!({
        "software_version": crosswatch_schema::SOFTWARE_VERSION,
        "build_profile": BUILD_PROFILE,
        "unix_time_s": crate::record::unix_time_s()?,
        "cores": std::thread::available_parallelism().map_or(0, |n| n.get()),
        "load_average_before": load_before,
        "load_average_after": load_after,
        "users_per_day": users,
        "short": {"days": short_days, "positions": short_positions,
                  "derive_s": short.wall_s, "peak_rss_mib": short.peak_rss_mib},
        "long": {"days": days, "positions": long_positions, "import_and_seal_s": import_s,
                 "derive_s": long.wall_s, "peak_rss_mib": long.peak_rss_mib,
                 "bytes": bytes, "bytes_per_position": bytes_per_position},
        "rss_long_vs_short": long.peak_rss_mib / short.peak_rss_mib,
        "wall_long_vs_linear": long.wall_s / linear_s,
        "add_day": {"positions": added_positions, "derive_s": added.wall_s,
                    "peak_rss_mib": added.peak_rss_mib,
                    "vs_one_day_of_full_derive": added.wall_s / one_day_s,
                    "days_written": written_days, "files_untouched": untouched,
                    "files_rewritten": rewritten, "files_removed": removed,
                    "new_day": new_day, "day_before": last_day,
                    "output": added.stdout},
        "formula_change": {"derive_s": changed.wall_s, "peak_rss_mib": changed.peak_rss_mib,
                           "output": changed.stdout.lines().next().unwrap_or_default()},
        "planner": planner,
    });
    let path = crate::record::write(&args.results, "bench-days", &record)?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&record)?);
    } else {
        println!(
            "partitioned derive over {days} days ({} build, {users} users a day)",
            BUILD_PROFILE
        );
        println!(
            "  {short_days:>3} days {short_positions:>11} positions  derive {:>7.1} s  peak RSS {:>6.0} MiB",
            short.wall_s, short.peak_rss_mib
        );
        println!(
            "  {days:>3} days {long_positions:>11} positions  derive {:>7.1} s  peak RSS {:>6.0} MiB",
            long.wall_s, long.peak_rss_mib
        );
        println!(
            "  RSS long/short {:.2}   wall long/linear {:.2}",
            record["rss_long_vs_short"], record["wall_long_vs_linear"]
        );
        println!(
            "  day {} added: derive {:.1} s = {:.2} × one day of the full derive; days written {:?}; {untouched} files untouched, {} rewritten, {removed} removed",
            days + 1,
            added.wall_s,
            added.wall_s / one_day_s,
            written_days,
            rewritten.len()
        );
        println!(
            "  formula change: derive {:.1} s, peak RSS {:.0} MiB",
            changed.wall_s, changed.peak_rss_mib
        );
        println!(
            "  bytes per position: log {:.1}, segments {:.1}, derived {:.1}",
            bytes_per_position["log"],
            bytes_per_position["segments"],
            bytes_per_position["derived"]
        );
        for q in &planner {
            println!(
                "  {:<42} {:>6} rows  cold {:.3} s  hot {:.3} s",
                q["query"].as_str().unwrap_or_default(),
                q["rows"],
                q["cold_new_process_s"].as_f64().unwrap_or(f64::NAN),
                q["hot_median_s"].as_f64().unwrap_or(f64::NAN)
            );
        }
        println!("record: {}", path.display());
    }
    Ok(())
}
