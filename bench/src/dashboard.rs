//! `crosswatch-bench dashboard`: how long each page of `crosswatch serve` takes to
//! fetch and draw in headless Chromium, on the PETS store and on the busy junction
//! of `days` over many days. Each page is measured as the page measures itself
//! (`body[data-render-ms]`: from the tab's first API request to the last drawing), on
//! its first showing after the server started (cold: the session is opened, files
//! are read for the first time) and then hot (the median of repeated showings), with
//! the server's own time for the page's API requests beside it. Targets: < 300 ms on
//! the PETS store, < 1 s over 30 busy days.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::Args;
use crosswatch_store::Store;

use crate::record::BUILD_PROFILE;
use crate::webdriver::{Driver, get, start_serve};

#[derive(Args, Debug)]
pub struct DashboardBenchArgs {
    /// The PETS 2009 S2.L1 world ground truth (`s2l1_world_gt.csv`).
    #[arg(long)]
    pets: PathBuf,
    /// The PETS site file (`examples/pets2009/site.toml`).
    #[arg(long, default_value = "examples/pets2009/site.toml")]
    pets_site: PathBuf,
    /// Days of the busy junction (generated as `days` does), or 0 to skip it.
    #[arg(long, default_value_t = 30)]
    days: u32,
    /// Road users a day of the busy junction.
    #[arg(long, default_value_t = 20_000)]
    users_per_day: usize,
    /// A busy store already derived (e.g. `days --keep-stores DIR` → DIR/long) to use
    /// instead of generating one.
    #[arg(long, conflicts_with = "keep_busy_store")]
    busy_store: Option<PathBuf>,
    /// Build the busy store in this new folder and keep it (for `--busy-store` later).
    #[arg(long)]
    keep_busy_store: Option<PathBuf>,
    /// Hot showings of each page (their median is reported).
    #[arg(long, default_value_t = 5)]
    repeats: usize,
    #[arg(long, default_value_t = 7)]
    seed: u64,
    /// Print the result as JSON instead of a table.
    #[arg(long)]
    json: bool,
    #[arg(long, default_value = "bench/results")]
    results: PathBuf,
    /// The `crosswatch` binary (default: the one beside this benchmark's binary).
    #[arg(long)]
    crosswatch: Option<PathBuf>,
}

/// The tabs, and the API requests each makes for the default filters.
const PAGES: [(&str, &[&str]); 5] = [
    ("overview", &["/api/overview?site={site}"]),
    (
        "counts",
        &["/api/counts?site={site}", "/api/tmc?site={site}"],
    ),
    (
        "safety",
        &[
            "/api/overview?site={site}&max_tracks=0",
            "/api/pyramid?site={site}",
            "/api/conflicts?site={site}",
            "/api/encounters?site={site}&sort=min_ttc_s&order=asc&limit=100",
        ],
    ),
    (
        "versions",
        &["/api/compare?from_version={from}&to_version={to}&site={site}&movers=10"],
    ),
    ("data", &["/api/runs"]),
];

fn crosswatch_ok(crosswatch: &Path, store: &Path, args: &[&str]) -> Result<()> {
    let out = Command::new(crosswatch)
        .arg("--store")
        .arg(store)
        .args(args)
        .output()
        .with_context(|| format!("running {}", crosswatch.display()))?;
    if !out.status.success() {
        bail!(
            "crosswatch {args:?} failed: {}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    Ok(())
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Every page of one store: first showing, hot median, and the server's time for
/// the page's requests (sequential, hot).
fn measure(
    crosswatch: &Path,
    store: &Path,
    site: &str,
    site_file: &Path,
    repeats: usize,
) -> Result<serde_json::Value> {
    let site_arg = site_file.to_string_lossy().into_owned();
    let server = start_serve(crosswatch, store, &["--site", &site_arg])?;
    let driver = Driver::start()?;
    let base = format!("http://{}/", server.addr);
    let mut pages = serde_json::Map::new();
    // Versions compare the oldest and the newest derived.
    let (_, _, body) = get(server.addr, "/api/sites", &[]);
    let sites: serde_json::Value = serde_json::from_slice(&body).context("/api/sites")?;
    let versions: Vec<i64> = sites["formula_versions"]
        .as_array()
        .map(|a| a.iter().filter_map(|v| v.as_i64()).collect())
        .unwrap_or_default();
    let (from, to) = (
        versions.first().copied().unwrap_or(1),
        versions.last().copied().unwrap_or(1),
    );
    for (n, (page, requests)) in PAGES.iter().enumerate() {
        if n == 0 {
            driver.goto(&format!("{base}#{page}"))?;
        } else {
            driver.js(&format!("location.hash = '#{page}'"))?;
        }
        driver.settle()?;
        let read = |key: &str| -> Result<f64> {
            let v = driver.js(&format!("return document.body.dataset.{key}"))?;
            v.as_str()
                .and_then(|s| s.parse().ok())
                .with_context(|| format!("the page's {key}: {v}"))
        };
        let first_ms = read("renderMs")?;
        let navigation_ms = if n == 0 {
            Some(read("firstRenderMs")?)
        } else {
            None
        };
        let mut hot = Vec::new();
        for _ in 0..repeats {
            // The page's Refresh button shows the tab again, from the API.
            driver.js("document.getElementById('refresh').click()")?;
            driver.settle()?;
            hot.push(read("renderMs")?);
        }
        let mut api_ms = 0.0;
        for r in requests.iter() {
            let target = r
                .replace("{site}", site)
                .replace("{from}", &from.to_string())
                .replace("{to}", &to.to_string());
            let t = Instant::now();
            let (status, _, body) = get(server.addr, &target, &[]);
            api_ms += t.elapsed().as_secs_f64() * 1e3;
            if status != 200 {
                bail!("{target}: {status} {}", String::from_utf8_lossy(&body));
            }
        }
        pages.insert(
            page.to_string(),
            serde_json::json!({
                "first_ms": first_ms,
                "first_since_navigation_ms": navigation_ms,
                "hot_median_ms": median(hot.clone()),
                "hot_ms": hot,
                "api_hot_ms": api_ms,
            }),
        );
    }
    Ok(serde_json::Value::Object(pages))
}

pub fn run(args: &DashboardBenchArgs) -> Result<()> {
    let crosswatch = match &args.crosswatch {
        Some(p) => p.clone(),
        None => std::env::current_exe()?.with_file_name("crosswatch"),
    };
    let dir = crate::derive::tempfile_dir()?.join("dashboard");
    std::fs::create_dir_all(&dir)?;
    let load_before = crate::record::load_average();

    // The PETS store: the ground truth, derived with its site, and an
    // approaching-only version to compare with.
    let pets = dir.join("pets");
    let pets_csv = args.pets.to_string_lossy().into_owned();
    let pets_site = args.pets_site.to_string_lossy().into_owned();
    crosswatch_ok(
        &crosswatch,
        &pets,
        &[
            "import",
            "trajectories",
            &pets_csv,
            "--site",
            "pets2009",
            "--start",
            "2009-03-31T12:00:00Z",
        ],
    )?;
    crosswatch_ok(&crosswatch, &pets, &["derive", "--site", &pets_site])?;
    crosswatch_ok(
        &crosswatch,
        &pets,
        &[
            "derive",
            "--site",
            &pets_site,
            "--set",
            "ttc.approaching_only=true",
        ],
    )?;
    eprintln!("dashboard bench: PETS store ready");
    let pets_pages = measure(
        &crosswatch,
        &pets,
        "pets2009",
        &args.pets_site,
        args.repeats,
    )?;

    // The busy junction.
    let mut busy = serde_json::Value::Null;
    if args.days > 0 || args.busy_store.is_some() {
        let junction_site = dir.join("junction.toml");
        std::fs::write(&junction_site, crate::days::SITE_TOML)?;
        let (store, positions) = match &args.busy_store {
            Some(s) => (s.clone(), None),
            None => {
                let store = match &args.keep_busy_store {
                    Some(keep) => {
                        if keep.exists() {
                            bail!("--keep-busy-store {}: already exists", keep.display());
                        }
                        keep.clone()
                    }
                    None => dir.join("busy"),
                };
                let mut positions = 0;
                {
                    let mut s = Store::open(&store)?;
                    for day in 0..args.days {
                        positions +=
                            crate::days::import_day(&mut s, day, args.users_per_day, args.seed)?;
                        eprintln!("dashboard bench: imported day {}/{}", day + 1, args.days);
                    }
                }
                let site_arg = junction_site.to_string_lossy().into_owned();
                crosswatch_ok(&crosswatch, &store, &["derive", "--site", &site_arg])?;
                // A second version that changes the pyramid, TTC and PET at once, so
                // that the formula versions page compares the most it can: levels,
                // and movers of both metrics.
                crosswatch_ok(
                    &crosswatch,
                    &store,
                    &[
                        "derive",
                        "--site",
                        &site_arg,
                        "--set",
                        "risk.theta_s=0.7",
                        "--set",
                        "pet.method=sampled_zone",
                        "--set",
                        "ttc.collision_distance_m=2",
                    ],
                )?;
                (store, Some(positions))
            }
        };
        eprintln!("dashboard bench: busy store ready");
        let pages = measure(
            &crosswatch,
            &store,
            "junction",
            &junction_site,
            args.repeats,
        )?;
        busy = serde_json::json!({
            "days": if args.busy_store.is_some() { None } else { Some(args.days) },
            "store": store.display().to_string(),
            "positions": positions,
            "users_per_day": args.users_per_day,
            "pages": pages,
        });
    }
    let _ = std::fs::remove_dir_all(&dir);

    let worst = |pages: &serde_json::Value, key: &str| -> f64 {
        pages
            .as_object()
            .map(|m| {
                m.values()
                    .filter_map(|p| p[key].as_f64())
                    .fold(0.0, f64::max)
            })
            .unwrap_or(0.0)
    };
    let record = serde_json::json!({
        "software_version": crosswatch_schema::SOFTWARE_VERSION,
        "build_profile": BUILD_PROFILE,
        "unix_time_s": crate::record::unix_time_s()?,
        "cores": std::thread::available_parallelism().map_or(0, |n| n.get()),
        "load_average_before": load_before,
        "load_average_after": crate::record::load_average(),
        "pets": { "pages": pets_pages },
        "busy": busy,
        "targets_ms": { "pets": 300, "busy": 1000 },
        "pets_worst_first_ms_vs_target": worst(&pets_pages, "first_ms") / 300.0,
        "pets_worst_hot_ms_vs_target": worst(&pets_pages, "hot_median_ms") / 300.0,
        "busy_worst_first_ms_vs_target": worst(&busy["pages"], "first_ms") / 1000.0,
        "busy_worst_hot_ms_vs_target": worst(&busy["pages"], "hot_median_ms") / 1000.0,
        "peak_rss_mib": crate::record::peak_rss_mib(),
    });
    let path = crate::record::write(&args.results, "bench-dashboard", &record)?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&record)?);
    } else {
        println!("dashboard page render times in headless Chromium ({BUILD_PROFILE} build), ms");
        println!("  store     page       first   hot (median)   server (hot)");
        for (name, pages) in [("pets", &pets_pages), ("busy", &busy["pages"])] {
            let Some(m) = pages.as_object() else { continue };
            for (page, p) in m {
                println!(
                    "  {name:<8}  {page:<9} {:>7.0}   {:>12.0}   {:>12.0}",
                    p["first_ms"].as_f64().unwrap_or(f64::NAN),
                    p["hot_median_ms"].as_f64().unwrap_or(f64::NAN),
                    p["api_hot_ms"].as_f64().unwrap_or(f64::NAN)
                );
            }
        }
        println!(
            "  worst / target: PETS first {:.2}, hot {:.2} (300 ms); busy first {:.2}, hot {:.2} (1 s)",
            record["pets_worst_first_ms_vs_target"]
                .as_f64()
                .unwrap_or(0.0),
            record["pets_worst_hot_ms_vs_target"]
                .as_f64()
                .unwrap_or(0.0),
            record["busy_worst_first_ms_vs_target"]
                .as_f64()
                .unwrap_or(0.0),
            record["busy_worst_hot_ms_vs_target"]
                .as_f64()
                .unwrap_or(0.0)
        );
        println!("  record: {}", path.display());
    }
    Ok(())
}
