//! The `crosswatch` command: composes ingest, the store and the query side.

mod bench;
mod bench_duckdb;
mod bench_ingest;
mod bench_planner;
mod calibrate_cmd;
mod eval_wildtrack;
mod eval_world;
mod ingest_cmd;
mod job_cmd;
mod output;
mod report_cmd;
mod reproject;
mod site_ingest_cmd;
mod synth_cmd;

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use clap::{Args, Parser, Subcommand};
use crosswatch_ingest::trajectory_csv::read_trajectory_csv;
use crosswatch_schema::{FormulaParams, NewRun, RunKind, SOFTWARE_VERSION, layout};
use crosswatch_store::{AppendOutcome, Store};
use indicatif::{ProgressBar, ProgressStyle};

#[derive(Parser, Debug)]
#[command(
    name = "crosswatch",
    version,
    about = "Traffic-camera safety analysis: an append-only event log and derived safety metrics"
)]
struct Cli {
    /// The store folder (SQLite log + Parquet segments).
    #[arg(
        long,
        global = true,
        env = "CROSSWATCH_STORE",
        default_value = "./crosswatch-store"
    )]
    store: PathBuf,

    /// Where sealed segments go and are read from: a folder, `file:///abs/path` or
    /// `s3://bucket/prefix` (credentials, region and endpoint from the usual `AWS_*`
    /// variables). Default: the store's `segments/` folder.
    #[arg(long, global = true, env = "CROSSWATCH_DATASET_URL")]
    dataset_url: Option<String>,

    #[command(subcommand)]
    command: Command,
}

/// The `--dataset-url` of this process, set once in `run`.
static DATASET_URL: std::sync::OnceLock<Option<String>> = std::sync::OnceLock::new();

#[derive(Subcommand, Debug)]
enum Command {
    /// Create the store (or migrate an existing one) and print its state.
    Init,
    /// Import data into the log.
    #[command(subcommand)]
    Import(ImportCommand),
    /// Calibrate cameras: chessboard intrinsics, stereo pairs, homographies.
    #[command(subcommand)]
    Calibrate(calibrate_cmd::CalibrateCommand),
    /// Ingest one camera's video: detect, refine, track, map to the ground, log; or, with
    /// --site, every camera of a site in parallel, fused on the ground plane.
    Ingest(ingest_cmd::IngestArgs),
    /// Render a synthetic multi-camera scene with ground truth (videos, camera and
    /// site files, MOTChallenge and world ground truth).
    Synth(synth_cmd::SynthArgs),
    /// Materialise every derived view for a formula version (new with --set).
    Derive(DeriveArgs),
    /// Pictures and tables for planners.
    #[command(subcommand)]
    Report(report_cmd::ReportCommand),
    /// A video run's input with each road user's box, id and class, coloured by its
    /// risk-pyramid level (none green, moderate yellow, high orange, fatal/injury red).
    Render(report_cmd::RenderArgs),
    /// Run SQL over the log and the derived views.
    Query(QueryArgs),
    /// Export for BI tools and notebooks.
    #[command(subcommand)]
    Export(ExportCommand),
    /// List the formula parameters (of the newest formula set, or the defaults).
    Formula,
    /// Verify the store: the SQLite log, and every listed Parquet file's size and hash.
    Check,
    /// Evaluate tracking results.
    #[command(subcommand)]
    Eval(EvalCommand),
    /// Run the detector over a video and print what it finds (no store needed).
    Detect(DetectArgs),
    /// Measure derive throughput and the log's append rate (no store needed).
    Bench(bench::BenchArgs),
    /// Run a job described by a `job.toml` (inputs, site, camera, dataset URL).
    #[command(subcommand)]
    Job(job_cmd::JobCommand),
    /// Print the SQL of a view for the newest formula set (for other engines).
    Sql {
        /// `positions`, `speeds`, `counts` or `occupancy_grid`.
        view: String,
    },
}

#[derive(Args, Debug)]
struct DetectArgs {
    /// The video file (anything OpenCV's FFmpeg backend decodes).
    video: PathBuf,
    /// The ONNX detector (YOLOX export, input `images`, output `output`).
    #[arg(long, env = "CROSSWATCH_MODEL")]
    model: PathBuf,
    /// ONNX Runtime's shared library (libonnxruntime.so).
    #[arg(long, env = "CROSSWATCH_ORT_LIB")]
    ort_lib: PathBuf,
    /// Frames to process from the start.
    #[arg(long, default_value_t = 25)]
    frames: u64,
    /// Minimum detection score.
    #[arg(long, default_value_t = 0.3)]
    score: f32,
    /// IoU above which overlapping boxes of a class are suppressed.
    #[arg(long, default_value_t = 0.45)]
    nms_iou: f32,
}

#[derive(Subcommand, Debug)]
enum ImportCommand {
    /// Ground-plane trajectories from a CSV `track_id,class,t,x,y` (t s, x y m).
    Trajectories(ImportTrajectoriesArgs),
}

#[derive(Args, Debug)]
pub(crate) struct ImportTrajectoriesArgs {
    /// The CSV file.
    pub file: PathBuf,
    /// The site the trajectories belong to (becomes the `site=` partition).
    #[arg(long)]
    pub site: String,
    /// UTC time of t = 0: Unix seconds or RFC 3339 (`2009-03-31T12:00:00Z`).
    #[arg(long, default_value = "0")]
    pub start: String,
}

#[derive(Args, Debug)]
struct DeriveArgs {
    /// Change a formula parameter, e.g. `--set risk.theta_s=0.7` (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    set: Vec<String>,
    /// Start from the thesis defaults instead of the newest formula set.
    #[arg(long)]
    from_defaults: bool,
    /// A site geometry file (zones, crosswalks; docs/movements.md): also derive
    /// movements, turning-movement counts and typed conflicts. A changed file is a new
    /// formula version.
    #[arg(long)]
    site: Option<PathBuf>,
}

#[derive(Args, Debug)]
struct QueryArgs {
    /// The SQL statement.
    sql: String,
    #[arg(long, value_enum, default_value_t = output::Format::Table)]
    format: output::Format,
    /// Formula version the view names show (default: the newest derived).
    #[arg(long)]
    formula_version: Option<i64>,
}

#[derive(Subcommand, Debug)]
enum EvalCommand {
    /// CLEAR MOT and identity metrics of a MOTChallenge prediction against ground truth.
    Mot {
        /// Ground truth, MOTChallenge CSV (frame,id,left,top,w,h,…).
        #[arg(long)]
        gt: PathBuf,
        /// Predictions, same format.
        #[arg(long)]
        pred: PathBuf,
        /// IoU at or above which a prediction matches a ground-truth box.
        #[arg(long, default_value_t = 0.5)]
        iou: f64,
        /// Print JSON instead of a table.
        #[arg(long)]
        json: bool,
    },
    /// Ground-plane MOTA, IDF1 and position error of a run against world ground truth.
    World(eval_world::EvalWorldArgs),
    /// Multi-camera fusion on the Wildtrack annotations: ground error and association.
    Wildtrack(eval_wildtrack::WildtrackArgs),
}

#[derive(Subcommand, Debug)]
enum ExportCommand {
    /// Write positions, formula sets and every derived view as Parquet files.
    Parquet {
        /// Output folder.
        #[arg(long)]
        out: PathBuf,
    },
    /// Occupancy cells as GeoJSON polygons (site metres, or WGS84 with a geo-reference).
    Geojson(report_cmd::GeojsonArgs),
    /// Write a video run's track points in MOTChallenge format (frame from 1, id = object).
    Mot {
        /// The run id (see `crosswatch query "SELECT * FROM runs"` or the ingest summary).
        #[arg(long)]
        run: i64,
        /// Only this class (e.g. pedestrian).
        #[arg(long)]
        class: Option<String>,
        #[arg(long)]
        out: PathBuf,
    },
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    match run(cli) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

fn runtime() -> Result<tokio::runtime::Runtime> {
    tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("starting the async runtime")
}

/// Opens the store and points it at `--dataset-url`, if one was given.
pub(crate) fn open_store(dir: &Path) -> Result<Store> {
    let mut store = Store::open(dir).with_context(|| format!("opening store {}", dir.display()))?;
    if let Some(Some(url)) = DATASET_URL.get() {
        store.set_dataset(open_dataset(url)?);
    }
    Ok(store)
}

/// A dataset by URL; object-store settings come from the `AWS_*` variables
/// (`AWS_ENDPOINT_URL`, `AWS_ACCESS_KEY_ID`, `AWS_REGION`, `AWS_ALLOW_HTTP`, …).
pub(crate) fn open_dataset(url: &str) -> Result<crosswatch_store::Dataset> {
    let options: Vec<(String, String)> = std::env::vars()
        .filter(|(k, _)| k.starts_with("AWS_"))
        .map(|(k, v)| (k.to_ascii_lowercase(), v))
        .collect();
    crosswatch_store::Dataset::open(url, &options).with_context(|| format!("opening dataset {url}"))
}

/// Sets the dataset of this process (once: from `--dataset-url` or a job file).
pub(crate) fn set_dataset_url(url: &str) -> Result<()> {
    match DATASET_URL.get() {
        Some(Some(given)) if given != url => {
            bail!("--dataset-url {given} and the job's dataset_url {url} differ")
        }
        Some(_) => Ok(()),
        None => {
            let _ = DATASET_URL.set(Some(url.to_owned()));
            Ok(())
        }
    }
}

fn run(cli: Cli) -> Result<()> {
    if cli.dataset_url.is_some() || !matches!(cli.command, Command::Job(_)) {
        let _ = DATASET_URL.set(cli.dataset_url.clone());
    }
    match cli.command {
        Command::Init => {
            let store = open_store(&cli.store)?;
            println!(
                "store {} ready (schema version {}, {} runs, {} segments)",
                cli.store.display(),
                store.schema_version()?,
                store.count_rows("runs")?,
                store.count_rows("segments")?
            );
            Ok(())
        }
        Command::Import(ImportCommand::Trajectories(args)) => {
            import_trajectories(&cli.store, &args)
        }
        Command::Ingest(args) => ingest_cmd::run(&cli.store, &args),
        Command::Calibrate(cmd) => calibrate_cmd::run(&cli.store, &cmd),
        Command::Report(cmd) => report_cmd::run(&cli.store, &cmd),
        Command::Render(args) => report_cmd::render(&cli.store, &args),
        Command::Export(ExportCommand::Geojson(args)) => report_cmd::geojson(&cli.store, &args),
        Command::Export(ExportCommand::Mot { run, class, out }) => {
            export_mot(&cli.store, run, class, &out)
        }
        Command::Derive(args) => derive(&cli.store, &args),
        Command::Query(args) => {
            let store = open_store(&cli.store)?;
            let rt = runtime()?;
            let batches = rt.block_on(async {
                let session = crosswatch_query::open(&store, args.formula_version).await?;
                crosswatch_query::run_sql(&session.ctx, &args.sql).await
            })?;
            output::print(&batches, args.format)
        }
        Command::Export(ExportCommand::Parquet { out }) => {
            let store = open_store(&cli.store)?;
            let written =
                runtime()?.block_on(crosswatch_query::export::export_parquet(&store, &out))?;
            for (path, info) in written {
                println!(
                    "{}  {} rows  {} bytes",
                    path.display(),
                    info.rows,
                    info.bytes
                );
            }
            Ok(())
        }
        Command::Formula => {
            let store = open_store(&cli.store)?;
            let (version, params) = newest_formula_set(&store)?;
            match version {
                Some(v) => println!("# formula version {v}"),
                None => println!("# defaults (no formula set in the log yet)"),
            }
            for (k, v) in params.entries() {
                println!("{k} = {v}");
            }
            Ok(())
        }
        Command::Check => {
            let store = open_store(&cli.store)?;
            let report = store.check()?;
            for p in &report.problems {
                let shown = if p.path.starts_with("derived/")
                    || p.path == store.log_path().display().to_string()
                {
                    cli.store.join(&p.path).display().to_string()
                } else {
                    store.dataset().display(&p.path)
                };
                eprintln!("{shown}: {}", p.what);
            }
            if !report.problems.is_empty() {
                bail!(
                    "store {} has {} problem(s)",
                    cli.store.display(),
                    report.problems.len()
                );
            }
            println!(
                "store {} is consistent: log ok, {} segments and {} derived files match the manifest",
                cli.store.display(),
                report.segments,
                report.derived_files
            );
            Ok(())
        }
        Command::Eval(EvalCommand::Mot {
            gt,
            pred,
            iou,
            json,
        }) => {
            if !(0.0..=1.0).contains(&iou) {
                bail!("--iou {iou}: must be in [0, 1]");
            }
            let gt = crosswatch_eval::read_mot(&gt)?;
            let pred = crosswatch_eval::read_mot(&pred)?;
            let metrics = crosswatch_eval::evaluate(&gt, &pred, iou);
            if json {
                println!("{}", metrics.to_json());
            } else {
                println!("{metrics}");
            }
            Ok(())
        }
        Command::Eval(EvalCommand::World(args)) => eval_world::run(&open_store(&cli.store)?, &args),
        Command::Synth(args) => synth_cmd::run(&args),
        Command::Eval(EvalCommand::Wildtrack(args)) => eval_wildtrack::run(&args),
        Command::Detect(args) => detect(&args),
        Command::Bench(args) => bench::run(&args),
        Command::Job(cmd) => job_cmd::run(&cmd),
        Command::Sql { view } => {
            let store = open_store(&cli.store)?;
            let (version, params) = newest_formula_set(&store)?;
            let version = version.unwrap_or(0);
            use crosswatch_query::views;
            let sql = match view.as_str() {
                "positions" => views::POSITIONS_VIEW.to_owned(),
                "speeds" => views::speeds_sql(&params, version),
                "counts" => views::counts_sql(&params, version),
                "occupancy_grid" => views::occupancy_grid_sql(&params, version),
                other => bail!(
                    "{other:?}: `crosswatch sql` prints positions, speeds, counts or occupancy_grid (the others use crosswatch's UDFs)"
                ),
            };
            println!("{sql}");
            Ok(())
        }
    }
}

fn export_mot(store_dir: &Path, run: i64, class: Option<String>, out: &Path) -> Result<()> {
    let store = open_store(store_dir)?;
    if !store.runs()?.iter().any(|r| r.run_id == run) {
        bail!("store {} has no run {run}", store_dir.display());
    }
    let boxes: Vec<crosswatch_eval::MotBox> = store
        .track_points_of_run(run)?
        .into_iter()
        .filter(|p| class.as_ref().is_none_or(|c| &p.class == c))
        .map(|p| crosswatch_eval::MotBox {
            frame: p.frame_index as u32 + 1,
            id: p.object_id,
            left_px: p.left_px,
            top_px: p.top_px,
            width_px: p.width_px,
            height_px: p.height_px,
            score: 1.0,
        })
        .collect();
    crosswatch_eval::write_mot(out, &boxes)?;
    println!("{}: {} boxes of run {run}", out.display(), boxes.len());
    Ok(())
}

fn newest_formula_set(store: &Store) -> Result<(Option<i64>, FormulaParams)> {
    Ok(match store.formula_sets()?.pop() {
        Some((v, p)) => (Some(v), p),
        None => (None, FormulaParams::default()),
    })
}

pub(crate) fn import_trajectories(store_dir: &Path, args: &ImportTrajectoriesArgs) -> Result<()> {
    layout::validate_site_name(&args.site)?;
    let start_unix_s = layout::parse_utc_s(&args.start).with_context(|| {
        format!(
            "--start {:?}: expected Unix seconds or RFC 3339 UTC (2009-03-31T12:00:00Z)",
            args.start
        )
    })?;
    let spinner = spinner(&format!("reading {}", args.file.display()));
    let file = read_trajectory_csv(&args.file, start_unix_s)?;
    spinner.set_message(format!(
        "appending {} tracks, {} points",
        file.tracks.len(),
        file.rows
    ));
    let mut store = open_store(store_dir)?;
    let run = NewRun {
        kind: RunKind::ImportTrajectories,
        site: args.site.clone(),
        camera: None,
        source_path: args.file.display().to_string(),
        content_sha256: file.content_sha256.clone(),
        params_json: serde_json::json!({ "start_unix_s": start_unix_s }).to_string(),
        software_version: SOFTWARE_VERSION.to_owned(),
    };
    let outcome = store.append_trajectory_import(&run, &file.tracks)?;
    spinner.set_message("sealing Parquet segments");
    let sealed = store.seal()?;
    spinner.finish_and_clear();
    match outcome {
        AppendOutcome::Added {
            run_id,
            objects,
            points,
        } => println!(
            "imported {} as run {run_id}: {objects} tracks, {points} points; sealed {} segment(s)",
            args.file.display(),
            sealed.len()
        ),
        AppendOutcome::AlreadyPresent { run_id } => println!(
            "{} with these parameters is already run {run_id}: nothing added",
            args.file.display()
        ),
    }
    Ok(())
}

fn derive(store_dir: &Path, args: &DeriveArgs) -> Result<()> {
    let mut store = open_store(store_dir)?;
    for (run_id, version, points) in reproject::refresh(&mut store)? {
        println!(
            "re-projected run {run_id} with calibration version {version}: {points} world points"
        );
    }
    let mut params = if args.from_defaults {
        FormulaParams::default()
    } else {
        newest_formula_set(&store)?.1
    };
    for kv in &args.set {
        let Some((k, v)) = kv.split_once('=') else {
            bail!("--set {kv:?}: expected KEY=VALUE (see `crosswatch formula` for the keys)");
        };
        params.set(k.trim(), v.trim())?;
    }
    let bar = ProgressBar::new(crosswatch_query::views::DERIVED_VIEWS.len() as u64);
    bar.set_style(
        ProgressStyle::with_template("{spinner} deriving [{bar:20}] {pos}/{len} {msg}")
            .expect("valid template")
            .progress_chars("=> "),
    );
    let site = args
        .site
        .as_ref()
        .map(|p| crosswatch_schema::SiteGeometry::load(p))
        .transpose()?;
    if site.is_some() {
        bar.set_length(
            (crosswatch_query::views::DERIVED_VIEWS.len()
                + crosswatch_query::views::SITE_VIEWS.len()) as u64,
        );
    } else {
        // Without a site file, derive the newest formula set without site geometry.
        params.site_geometry_sha256 = None;
    }
    let report = runtime()?.block_on(crosswatch_query::derive_with_site(
        &mut store,
        &params,
        site.as_ref(),
        &mut |view| {
            bar.set_message(view.to_owned());
            bar.inc(1);
        },
    ))?;
    bar.finish_and_clear();
    if report.up_to_date {
        println!(
            "formula version {} is already derived from the current log: nothing to do",
            report.formula_version
        );
        return Ok(());
    }
    println!(
        "derived formula version {}{} from {} positions in {:.2} s:",
        report.formula_version,
        if report.new_formula_set {
            " (new formula set)"
        } else {
            ""
        },
        report.input_rows,
        report.elapsed_s
    );
    for (view, rows, secs) in &report.views {
        println!("  {view:<15} {rows:>10} rows  {secs:>7.2} s");
    }
    Ok(())
}

fn detect(args: &DetectArgs) -> Result<()> {
    use crosswatch_ingest::detect::{Detector, YoloxDetector};
    let mut detector = YoloxDetector::new(&args.ort_lib, &args.model, args.score, args.nms_iou)?;
    let video = crosswatch_ingest::video::VideoSource::open(&args.video)?;
    println!(
        "{}: {}x{} px, {:.2} fps, {} frames",
        args.video.display(),
        video.width_px(),
        video.height_px(),
        video.fps(),
        video
            .frame_count()
            .map_or("?".to_owned(), |n| n.to_string())
    );
    let total = video
        .frame_count()
        .map_or(args.frames, |n| n.min(args.frames));
    let bar = ProgressBar::new(total);
    bar.set_style(
        ProgressStyle::with_template("{spinner} detecting [{bar:20}] {pos}/{len} frames {msg}")
            .expect("valid template")
            .progress_chars("=> "),
    );
    let mut per_class: std::collections::BTreeMap<String, u64> = Default::default();
    let (mut frames, mut busy_s) = (0u64, 0.0f64);
    for frame in video.take(args.frames as usize) {
        let frame = frame?;
        let t = std::time::Instant::now();
        let found = detector.detect(&frame.image)?;
        busy_s += t.elapsed().as_secs_f64();
        for d in &found {
            *per_class.entry(d.class.to_string()).or_default() += 1;
        }
        frames += 1;
        bar.inc(1);
    }
    bar.finish_and_clear();
    println!(
        "{frames} frames, {:.1} ms per frame in the detector",
        1000.0 * busy_s / frames.max(1) as f64
    );
    for (class, n) in per_class {
        println!(
            "  {class:<14} {n:>6} detections ({:.1} per frame)",
            n as f64 / frames.max(1) as f64
        );
    }
    Ok(())
}

fn spinner(msg: &str) -> ProgressBar {
    let bar = ProgressBar::new_spinner();
    bar.set_message(msg.to_owned());
    bar.enable_steady_tick(std::time::Duration::from_millis(120));
    bar
}
