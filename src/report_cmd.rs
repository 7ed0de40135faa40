//! `crosswatch report …` and `crosswatch export geojson`: what planners look at.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand, ValueEnum};
use crosswatch_orchestrate::StoreConfig;
use crosswatch_report::{
    CameraView, GeoReference, HeatmapOptions, TrajectoryOptions, ZonesOptions,
};
use crosswatch_schema::{RoadUserClass, layout};

#[derive(Subcommand, Debug)]
pub enum ReportCommand {
    /// The occupancy grid as a PNG heat map (top-down, or over a camera frame).
    Heatmap(HeatmapArgs),
    /// Trajectories coloured by class as a PNG.
    Trajectories(TrajectoryArgs),
    /// Counts, speeds, interactions by risk level, lowest TTC/PET events.
    Summary(SummaryArgs),
    /// A site file's zones and count lines over a camera frame as a PNG.
    Zones(ZonesArgs),
    /// What changed between two formula versions: parameters, rows per view, counts
    /// by level, conflicts by type, and the pairs whose TTC or PET moved most.
    Compare(CompareArgs),
}

#[derive(Args, Debug)]
pub struct CompareArgs {
    /// The earlier formula version.
    #[arg(long)]
    from_version: i64,
    /// The later formula version.
    #[arg(long)]
    to_version: i64,
    /// Only this site (default: every site).
    #[arg(long)]
    site: Option<String>,
    /// How many pairs to list per metric.
    #[arg(long, default_value_t = 10)]
    movers: usize,
    #[arg(long, value_enum, default_value_t = CompareFormat::Md)]
    format: CompareFormat,
}

#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum CompareFormat {
    Md,
    Json,
}

#[derive(Args, Debug)]
pub struct ZonesArgs {
    /// The site geometry file (zones, count lines; docs/movements.md).
    #[arg(long = "site", value_name = "SITE.toml")]
    site_file: PathBuf,
    /// The camera file (homography or Tsai calibration) …
    #[arg(long)]
    over: PathBuf,
    /// … and a background: an image, or a video whose first frame is used.
    #[arg(long)]
    background: PathBuf,
    /// Also draw the site's trajectories from the store, under the zones.
    #[arg(long)]
    trajectories: bool,
    #[arg(long)]
    out: PathBuf,
}

#[derive(Args, Debug)]
pub struct Common {
    #[arg(long)]
    site: String,
    /// Formula version (default: the newest derived).
    #[arg(long)]
    formula_version: Option<i64>,
}

#[derive(Args, Debug)]
pub struct Over {
    /// Draw over this camera's view: its camera file (homography or Tsai calibration) …
    #[arg(long, requires = "background")]
    over: Option<PathBuf>,
    /// … and a background: an image, or a video whose first frame is used.
    #[arg(long)]
    background: Option<PathBuf>,
}

#[derive(Args, Debug)]
pub struct HeatmapArgs {
    #[command(flatten)]
    common: Common,
    /// Only this class.
    #[arg(long)]
    class: Option<String>,
    /// From this UTC time (Unix s or RFC 3339), inclusive.
    #[arg(long)]
    from: Option<String>,
    /// To this UTC time, exclusive.
    #[arg(long)]
    to: Option<String>,
    #[command(flatten)]
    over: Over,
    #[arg(long)]
    out: PathBuf,
}

#[derive(Args, Debug)]
pub struct TrajectoryArgs {
    #[command(flatten)]
    common: Common,
    #[arg(long)]
    class: Option<String>,
    #[command(flatten)]
    over: Over,
    #[arg(long)]
    out: PathBuf,
}

#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum SummaryFormat {
    Md,
    Csv,
    Json,
}

#[derive(Args, Debug)]
pub struct SummaryArgs {
    #[command(flatten)]
    common: Common,
    /// Interval: seconds, or with a unit (15m, 1h).
    #[arg(long, default_value = "15m")]
    interval: String,
    #[arg(long, value_enum, default_value_t = SummaryFormat::Md)]
    format: SummaryFormat,
}

#[derive(Args, Debug)]
pub struct GeojsonArgs {
    #[command(flatten)]
    common: Common,
    /// Geo-reference: latitude of the site's origin, degrees (WGS84).
    #[arg(long, allow_hyphen_values = true, requires_all = ["origin_lon_deg", "bearing_deg"])]
    origin_lat_deg: Option<f64>,
    /// Longitude of the site's origin, degrees (WGS84).
    #[arg(long, allow_hyphen_values = true)]
    origin_lon_deg: Option<f64>,
    /// Bearing of the site's +y axis, degrees clockwise from true north.
    #[arg(long, allow_hyphen_values = true)]
    bearing_deg: Option<f64>,
    #[arg(long)]
    out: PathBuf,
}

#[derive(Args, Debug)]
pub struct RenderArgs {
    /// The video run (its id from the ingest summary).
    #[arg(long)]
    run: i64,
    /// The output video (.mp4 or .avi).
    #[arg(long)]
    out: PathBuf,
    /// The input video, when it has moved since the run (default: the run's source path).
    #[arg(long)]
    video: Option<PathBuf>,
    /// Formula version of the risk levels (default: the newest derived).
    #[arg(long)]
    formula_version: Option<i64>,
    /// Render at most this many frames.
    #[arg(long)]
    max_frames: Option<u64>,
}

pub fn render(config: &StoreConfig, a: &RenderArgs) -> Result<()> {
    use std::collections::BTreeMap;

    let store = config.open()?;
    let Some(run) = store.runs()?.into_iter().find(|r| r.run_id == a.run) else {
        bail!("store {} has no run {}", config.dir.display(), a.run);
    };
    if run.kind != "ingest_video" {
        bail!("run {} is a {} run, not a video run", a.run, run.kind);
    }
    let video = a
        .video
        .clone()
        .unwrap_or_else(|| PathBuf::from(&run.source_path));
    // Risk level per (object, instant to the millisecond), when derived.
    let levels = crate::runtime()?.block_on(async {
        let session = crosswatch_query::open(&store, a.formula_version).await?;
        crosswatch_report::risk_levels_of_run(&session, &run.site, &run.run_key).await
    })?;
    let mut boxes: BTreeMap<u64, Vec<crosswatch_report::AnnotatedBox>> = BTreeMap::new();
    for p in store.track_points_of_run(a.run)? {
        boxes
            .entry(p.frame_index)
            .or_default()
            .push(crosswatch_report::AnnotatedBox {
                left_px: p.left_px,
                top_px: p.top_px,
                width_px: p.width_px,
                height_px: p.height_px,
                label: format!("{} {}", p.object_id, p.class),
                level: levels
                    .get(&(p.object_id, (p.t_s * 1000.0).round() as i64))
                    .copied(),
                highlight: true,
            });
    }
    let stats = crosswatch_report::render_video(&video, &boxes, &a.out, a.max_frames)?;
    println!(
        "{}: {} frames, {} boxes{}",
        a.out.display(),
        stats.frames,
        stats.boxes,
        if levels.is_empty() {
            " (nothing derived yet: boxes grey; run `crosswatch derive`)"
        } else {
            ""
        }
    );
    Ok(())
}

fn class(text: &Option<String>) -> Result<Option<RoadUserClass>> {
    crate::class_flag(text.as_deref())
}

fn interval_s(text: &str) -> Result<f64> {
    let (number, unit) = match text.trim().strip_suffix('h') {
        Some(n) => (n, 3600.0),
        None => match text.trim().strip_suffix('m') {
            Some(n) => (n, 60.0),
            None => (text.trim().strip_suffix('s').unwrap_or(text.trim()), 1.0),
        },
    };
    let v: f64 = number
        .parse()
        .with_context(|| format!("--interval {text:?}: expected e.g. 900, 15m or 1h"))?;
    if !(v.is_finite() && v > 0.0) {
        bail!("--interval {text:?} must be positive");
    }
    Ok(v * unit)
}

/// The camera view of `--over` and `--background`, when given.
fn camera_view(over: &Over) -> Result<Option<CameraView>> {
    let (Some(camera), Some(background)) = (&over.over, &over.background) else {
        return Ok(None);
    };
    Ok(Some(CameraView::of_camera_file(camera, background)?))
}

fn session(
    config: &StoreConfig,
    common: &Common,
) -> Result<(tokio::runtime::Runtime, crosswatch_query::Session)> {
    layout::validate_site_name(&common.site)?;
    let store = config.open()?;
    let rt = crate::runtime()?;
    let session = rt.block_on(crosswatch_query::open(&store, common.formula_version))?;
    Ok((rt, session))
}

fn parse_time(t: &Option<String>) -> Result<Option<f64>> {
    t.as_ref()
        .map(|s| {
            layout::parse_utc_s(s)
                .with_context(|| format!("{s:?}: expected Unix seconds or RFC 3339 UTC"))
        })
        .transpose()
}

pub fn run(config: &StoreConfig, cmd: &ReportCommand) -> Result<()> {
    match cmd {
        ReportCommand::Heatmap(a) => {
            let (rt, s) = session(config, &a.common)?;
            let range = match (parse_time(&a.from)?, parse_time(&a.to)?) {
                (None, None) => None,
                (from, to) => Some((from.unwrap_or(f64::MIN), to.unwrap_or(f64::MAX))),
            };
            let options = HeatmapOptions {
                over: camera_view(&a.over)?,
                ..HeatmapOptions::default()
            };
            let r = rt.block_on(crosswatch_report::heatmap_png(
                &s,
                &a.common.site,
                class(&a.class)?,
                range,
                &a.out,
                &options,
            ))?;
            println!(
                "{}: {}×{} px, {} cells",
                r.path.display(),
                r.width_px,
                r.height_px,
                r.items_drawn
            );
        }
        ReportCommand::Trajectories(a) => {
            let (rt, s) = session(config, &a.common)?;
            let options = TrajectoryOptions {
                over: camera_view(&a.over)?,
                class: class(&a.class)?,
                ..TrajectoryOptions::default()
            };
            let r = rt.block_on(crosswatch_report::trajectories_png(
                &s,
                &a.common.site,
                &a.out,
                &options,
            ))?;
            println!(
                "{}: {}×{} px, {} trajectories",
                r.path.display(),
                r.width_px,
                r.height_px,
                r.items_drawn
            );
        }
        ReportCommand::Zones(a) => {
            let geometry = crosswatch_geometry::SiteGeometry::load(&a.site_file)?;
            let over = Over {
                over: Some(a.over.clone()),
                background: Some(a.background.clone()),
            };
            let view =
                camera_view(&over)?.context("a camera view needs --over and --background")?;
            let options = ZonesOptions {
                trajectories: a.trajectories,
                ..ZonesOptions::default()
            };
            let common = Common {
                site: geometry.site.clone(),
                formula_version: None,
            };
            let (rt, s) = if a.trajectories {
                let (rt, s) = session(config, &common)?;
                (rt, Some(s))
            } else {
                (tokio::runtime::Builder::new_current_thread().build()?, None)
            };
            let r = rt.block_on(crosswatch_report::zones_png(
                &geometry,
                &view,
                s.as_ref(),
                &a.out,
                &options,
            ))?;
            println!(
                "{}: {}×{} px, {} of {} zones drawn, {} count lines",
                r.path.display(),
                r.width_px,
                r.height_px,
                r.items_drawn,
                geometry.zones.len(),
                geometry.count_lines.len()
            );
        }
        ReportCommand::Compare(a) => {
            if let Some(site) = &a.site {
                layout::validate_site_name(site)?;
            }
            let store = config.open()?;
            let rt = crate::runtime()?;
            let session = rt.block_on(crosswatch_query::open(&store, None))?;
            let comparison = rt.block_on(crosswatch_report::compare(
                &session,
                &crosswatch_report::CompareOptions {
                    from_version: a.from_version,
                    to_version: a.to_version,
                    site: a.site.clone(),
                    movers: a.movers,
                },
            ))?;
            match a.format {
                CompareFormat::Md => print!("{}", comparison.to_markdown()),
                CompareFormat::Json => {
                    println!("{}", serde_json::to_string_pretty(&comparison.to_json())?)
                }
            }
        }
        ReportCommand::Summary(a) => {
            let (rt, s) = session(config, &a.common)?;
            let summary = rt.block_on(crosswatch_report::summary(
                &s,
                &a.common.site,
                interval_s(&a.interval)?,
            ))?;
            match a.format {
                SummaryFormat::Md => print!("{}", summary.to_markdown()),
                SummaryFormat::Csv => print!("{}", summary.to_csv()),
                SummaryFormat::Json => {
                    println!("{}", serde_json::to_string_pretty(&summary.to_json())?)
                }
            }
        }
    }
    Ok(())
}

pub fn geojson(config: &StoreConfig, a: &GeojsonArgs) -> Result<()> {
    let (rt, s) = session(config, &a.common)?;
    let georef = match (a.origin_lat_deg, a.origin_lon_deg, a.bearing_deg) {
        (Some(lat), Some(lon), Some(bearing)) => Some(GeoReference {
            origin_lat_deg: lat,
            origin_lon_deg: lon,
            bearing_deg: bearing,
        }),
        _ => None,
    };
    let value = rt.block_on(crosswatch_report::geojson(
        &s,
        &a.common.site,
        georef.as_ref(),
    ))?;
    std::fs::write(&a.out, serde_json::to_string(&value)?)
        .with_context(|| format!("{}: cannot write", a.out.display()))?;
    let cells = value["features"].as_array().map_or(0, Vec::len);
    println!("{}: {cells} cells", a.out.display());
    Ok(())
}
