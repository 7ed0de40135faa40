//! The `crosswatch` command: parses arguments, calls the library crates, prints.

mod calibrate_cmd;
mod eval_cmd;
mod ingest_cmd;
mod output;
mod progress;
mod report_cmd;
mod synth_cmd;

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use clap::{Args, Parser, Subcommand};
use crosswatch_orchestrate::derive::{DeriveRequest, derive, newest_formula_set};
use crosswatch_orchestrate::import::{ImportSummary, import_trajectories};
use crosswatch_orchestrate::{StoreConfig, camera_ingest};
use crosswatch_schema::RoadUserClass;
use crosswatch_store::AppendOutcome;

use crate::progress::Bar;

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

    /// How long a write waits for another process holding the log's write lock
    /// (each holds it for milliseconds), in seconds, before failing.
    #[arg(
        long,
        global = true,
        env = "CROSSWATCH_LOCK_WAIT_S",
        default_value_t = 60.0,
        value_parser = parse_lock_wait_s
    )]
    lock_wait_s: f64,

    #[command(subcommand)]
    command: Command,
}

fn parse_lock_wait_s(text: &str) -> Result<f64, String> {
    match text.parse::<f64>() {
        Ok(v) if v.is_finite() && (0.0..=86_400.0).contains(&v) => Ok(v),
        _ => Err(format!("{text:?}: expected seconds from 0 to 86400")),
    }
}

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
    /// Watch every live camera of a site (each camera a `stream` URL): one run per camera
    /// and UTC hour, and a fused run per hour, until stopped.
    Watch(ingest_cmd::WatchArgs),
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
    /// List the runs in the log: what was imported or ingested, from where, with which
    /// parameters and software, and whether it completed (the `runs` table).
    Runs {
        /// Output format.
        #[arg(long, value_enum, default_value_t = output::Format::Table)]
        format: output::Format,
    },
    /// Verify the store: the SQLite log, every Parquet file the log or a dataset
    /// manifest names (present, size, sha256), rows sealed twice, unwritten manifests.
    Check,
    /// Finish what crashes left behind: write the manifests of sealed batches that
    /// have none, remove this store's stray files, remove superseded manifests.
    Repair,
    /// Evaluate tracking results.
    #[command(subcommand)]
    Eval(eval_cmd::EvalCommand),
    /// Run the detector over a video and print what it finds (no store needed).
    Detect(eval_cmd::DetectArgs),
    /// Run a job described by a `job.toml` (inputs, site, camera, dataset URL).
    #[command(subcommand)]
    Job(ingest_cmd::JobCommand),
    /// The planner's dashboard: a read-only local web page and JSON API over the store
    /// (docs/dashboard.md).
    Serve(ServeArgs),
    /// Print the SQL of a view for the newest formula set (for other engines).
    Sql {
        /// `positions`, `speeds`, `counts` or `occupancy_grid`.
        view: String,
    },
}

#[derive(Subcommand, Debug)]
enum ImportCommand {
    /// Ground-plane trajectories from a CSV `track_id,class,t,x,y` (t s, x y m).
    Trajectories(ImportTrajectoriesArgs),
}

#[derive(Args, Debug)]
struct ImportTrajectoriesArgs {
    /// The CSV file.
    file: PathBuf,
    /// The site the trajectories belong to (becomes the `site=` partition).
    #[arg(long)]
    site: String,
    /// UTC time of t = 0: Unix seconds or RFC 3339 (`2009-03-31T12:00:00Z`).
    #[arg(long, default_value = "0")]
    start: String,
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
    /// Partitions (site, day) derived at once, each on cores/jobs threads; peak
    /// memory grows with it (docs/derive.md).
    #[arg(long, default_value_t = 1)]
    jobs: usize,
    /// Derive only this partition, `SITE:YYYY-MM-DD` (repeatable): one task of a
    /// cluster job. Reads the log, writes only the partition's files and manifest.
    #[arg(long, value_name = "SITE:DATE")]
    partition: Vec<String>,
    /// Append the formula set and bring the day index up to date, then print the
    /// stale partitions, one `SITE:DATE` per line, and derive nothing.
    #[arg(long, conflicts_with = "partition")]
    plan: bool,
}

#[derive(Args, Debug)]
struct ServeArgs {
    /// Address to listen on. Anything but loopback needs --token.
    #[arg(long, default_value = "127.0.0.1:8080")]
    bind: std::net::SocketAddr,
    /// A secret every request must carry (open `/?token=…` once; API clients send
    /// `Authorization: Bearer …`). Required to bind a non-loopback address.
    #[arg(long, env = "CROSSWATCH_SERVE_TOKEN", hide_env_values = true)]
    token: Option<String>,
    /// A site file (zones, count lines) to draw on the overview; repeat per site.
    #[arg(long = "site")]
    sites: Vec<PathBuf>,
    /// A folder holding recordings that moved since their ingest (found by file
    /// name, checked by content hash) for the encounters' stills; repeatable.
    #[arg(long = "videos")]
    video_dirs: Vec<PathBuf>,
    /// Let the page derive a new formula version (`POST /api/derive`, with a CSRF
    /// token), as `crosswatch derive --set …` does. Without it nothing is written.
    #[arg(long)]
    allow_derive: bool,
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
    // Test builds only: crash at a named durable step (tests/it/crash.rs).
    if let Err(e) = crosswatch_store::failpoint::arm_from_env() {
        eprintln!("error: {e}");
        return std::process::ExitCode::FAILURE;
    }
    let cli = Cli::parse();
    match run(cli) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

pub(crate) fn runtime() -> Result<tokio::runtime::Runtime> {
    tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("starting the async runtime")
}

/// The store of `--store` and `--dataset-url`; object-store settings come from the
/// `AWS_*` variables (`AWS_ENDPOINT_URL`, `AWS_ACCESS_KEY_ID`, `AWS_REGION`, …).
fn store_config(cli: &Cli) -> StoreConfig {
    StoreConfig {
        dir: cli.store.clone(),
        dataset_url: cli.dataset_url.clone(),
        object_store_options: std::env::vars()
            .filter(|(k, _)| k.starts_with("AWS_"))
            .map(|(k, v)| (k.to_ascii_lowercase(), v))
            .collect(),
        lock_wait: Some(std::time::Duration::from_secs_f64(cli.lock_wait_s)),
    }
}

/// `--class` as a road-user class.
pub(crate) fn class_flag(text: Option<&str>) -> Result<Option<RoadUserClass>> {
    text.map(|c| {
        c.parse::<RoadUserClass>()
            .map_err(|e| anyhow::anyhow!("--class {c:?}: {e}"))
    })
    .transpose()
}

fn run(cli: Cli) -> Result<()> {
    let config = store_config(&cli);
    match cli.command {
        Command::Init => {
            let store = config.open()?;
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
            let start_unix_s = camera_ingest::parse_start_unix_s("--start", &args.start)?;
            let summary = import_trajectories(
                &config,
                &args.file,
                &args.site,
                start_unix_s,
                &Bar::spinner(),
            )?;
            print_import(&args.file, &summary);
            Ok(())
        }
        Command::Ingest(args) => ingest_cmd::run(&config, &args),
        Command::Watch(args) => ingest_cmd::watch(&config, &args),
        Command::Calibrate(cmd) => calibrate_cmd::run(&config, &cmd),
        Command::Report(cmd) => report_cmd::run(&config, &cmd),
        Command::Render(args) => report_cmd::render(&config, &args),
        Command::Export(ExportCommand::Geojson(args)) => report_cmd::geojson(&config, &args),
        Command::Export(ExportCommand::Mot { run, class, out }) => {
            let class = class_flag(class.as_deref())?;
            let n = crosswatch_orchestrate::export::export_mot(&config, run, class, &out)?;
            println!("{}: {n} boxes of run {run}", out.display());
            Ok(())
        }
        Command::Derive(args) => derive_cmd(&config, &args),
        Command::Query(args) => {
            let store = config.open()?;
            let batches = runtime()?.block_on(async {
                let session = crosswatch_query::open(&store, args.formula_version).await?;
                crosswatch_query::run_sql(&session.ctx, &args.sql).await
            })?;
            output::print(&batches, args.format)
        }
        Command::Export(ExportCommand::Parquet { out }) => {
            let store = config.open()?;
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
            let store = config.open()?;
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
        Command::Runs { format } => {
            let store = config.open()?;
            let runs = store.catalogue_table("runs")?;
            // A terminal table leaves out the long columns (hash, parameters, key).
            let runs = match format {
                output::Format::Table => {
                    let shown = ["run_id", "kind", "site", "camera", "source_path", "objects"]
                        .into_iter()
                        .chain(["frames", "status", "software_version", "created_at"]);
                    let schema = runs.schema();
                    let columns: Vec<usize> = shown
                        .map(|c| schema.index_of(c))
                        .collect::<Result<_, _>>()?;
                    runs.project(&columns)?
                }
                _ => runs,
            };
            output::print(&[runs], format)
        }
        Command::Check => check(&config),
        Command::Repair => repair(&config),
        Command::Eval(cmd) => eval_cmd::run(&config, &cmd),
        Command::Synth(args) => synth_cmd::run(&args),
        Command::Detect(args) => eval_cmd::detect(&args),
        Command::Job(cmd) => ingest_cmd::job(&config, &cmd),
        Command::Serve(args) => serve(&config, args),
        Command::Sql { view } => {
            let store = config.open()?;
            let (version, params) = newest_formula_set(&store)?;
            let version = version.unwrap_or(0);
            use crosswatch_query::views;
            let reference = views::VIEWS
                .iter()
                .find(|v| v.name == view)
                .and_then(|v| v.reference_sql);
            let sql = match (view.as_str(), reference) {
                ("positions", _) => views::positions_view_sql(),
                (_, Some(sql)) => sql(&params, version),
                (other, None) => {
                    let printable: Vec<&str> = views::VIEWS
                        .iter()
                        .filter(|v| v.reference_sql.is_some())
                        .map(|v| v.name)
                        .collect();
                    bail!(
                        "{other:?}: `crosswatch sql` prints positions, {} (the others use crosswatch's passes and UDFs)",
                        printable.join(", ")
                    )
                }
            };
            println!("{sql}");
            Ok(())
        }
    }
}

fn serve(config: &StoreConfig, args: ServeArgs) -> Result<()> {
    let options = crosswatch_serve::ServeOptions {
        bind: args.bind,
        token: args.token,
        site_files: args.sites,
        video_dirs: args.video_dirs,
        allow_derive: args.allow_derive,
    };
    options.check()?;
    let opener_config = config.clone();
    let derive_config = config.clone();
    // The page's derivations: the derive job, as `crosswatch derive` runs it.
    let deriver: crosswatch_serve::Deriver = Box::new(move |call| {
        let request = DeriveRequest {
            set: call.set.clone(),
            from_defaults: call.from_defaults,
            site: call.site.clone(),
            options: crosswatch_query::DeriveOptions::default(),
        };
        let summary = tokio::runtime::Handle::current()
            .block_on(derive(
                &derive_config,
                &request,
                &crosswatch_orchestrate::NoProgress,
            ))
            .map_err(|e| format!("{:#}", anyhow::Error::from(e)))?;
        let r = &summary.report;
        Ok(crosswatch_serve::DeriveDone {
            formula_version: r.formula_version,
            new_formula_set: r.new_formula_set,
            up_to_date: r.up_to_date,
            partitions_derived: r.partitions_derived.len(),
            partitions: r.partitions,
        })
    });
    let state = crosswatch_serve::AppState::new(
        &config.dir,
        Box::new(move || opener_config.open().map_err(|e| format!("{e:#}"))),
        &options,
        options.allow_derive.then_some(deriver),
    )?;
    runtime()?.block_on(crosswatch_serve::serve(
        std::sync::Arc::new(state),
        &options,
        |addr| {
            use std::io::Write;
            println!("crosswatch dashboard on http://{addr}/ (Ctrl-C stops it)");
            let _ = std::io::stdout().flush();
        },
    ))?;
    Ok(())
}

fn check(config: &StoreConfig) -> Result<()> {
    let store = config.open()?;
    let report = store.check()?;
    for p in &report.problems {
        let shown =
            if p.path.starts_with("derived/") || p.path == store.log_path().display().to_string() {
                config.dir.join(&p.path).display().to_string()
            } else {
                store.dataset().display(&p.path)
            };
        eprintln!("{shown}: {}", p.what);
    }
    if !report.problems.is_empty() {
        bail!(
            "store {} has {} problem(s)",
            config.dir.display(),
            report.problems.len()
        );
    }
    println!(
        "store {} is consistent: log ok, {} segments and {} derived files match the manifest; {} dataset manifests checked",
        config.dir.display(),
        report.segments,
        report.derived_files,
        report.manifests
    );
    if !report.strays.is_empty() {
        println!(
            "note: {} file(s) of this store left by an interrupted seal are named by nothing (invisible to readers; the next seal or `crosswatch repair` removes them)",
            report.strays.len()
        );
    }
    Ok(())
}

fn repair(config: &StoreConfig) -> Result<()> {
    let mut store = config.open()?;
    let report = store.repair()?;
    for m in &report.superseded_manifests_removed {
        println!("removed superseded manifest {}", store.dataset().display(m));
    }
    println!(
        "store {}: {} manifest(s) written, {} stray file(s) removed, {} superseded manifest(s) removed",
        config.dir.display(),
        report.manifests_written,
        report.strays_removed,
        report.superseded_manifests_removed.len()
    );
    Ok(())
}

pub(crate) fn print_import(file: &Path, summary: &ImportSummary) {
    match summary.outcome {
        AppendOutcome::Added {
            run_id,
            objects,
            points,
        } => println!(
            "imported {} as run {run_id}: {objects} tracks, {points} points; sealed {} segment(s)",
            file.display(),
            summary.sealed_segments
        ),
        AppendOutcome::AlreadyPresent { run_id } => println!(
            "{} with these parameters is already run {run_id}: nothing added",
            file.display()
        ),
    }
}

fn derive_cmd(config: &StoreConfig, args: &DeriveArgs) -> Result<()> {
    let mut only = Vec::new();
    for p in &args.partition {
        let Some((site, date)) = p.rsplit_once(':') else {
            anyhow::bail!("--partition {p:?}: expected SITE:YYYY-MM-DD");
        };
        only.push((site.to_owned(), date.to_owned()));
    }
    if args.jobs == 0 {
        anyhow::bail!("--jobs 0: at least one partition at a time");
    }
    let request = DeriveRequest {
        set: args.set.clone(),
        from_defaults: args.from_defaults,
        site: args
            .site
            .as_ref()
            .map(|p| crosswatch_geometry::SiteGeometry::load(p))
            .transpose()?,
        options: crosswatch_query::DeriveOptions {
            jobs: args.jobs,
            only,
            plan_only: args.plan,
            read_everything: false,
        },
    };
    let bar = Bar::new("{spinner} deriving {pos} partitions {msg}");
    let summary = runtime()?.block_on(derive(config, &request, &bar))?;
    drop(bar);
    for r in &summary.reprojected {
        println!(
            "re-projected run {} with calibration version {}: {} world points{}",
            r.run_id,
            r.calibration_version,
            r.world_points,
            if r.unmappable_points > 0 {
                format!(
                    "; {} track points left out (their decision point does not map to the ground under this calibration)",
                    r.unmappable_points
                )
            } else {
                String::new()
            }
        );
    }
    let report = &summary.report;
    if args.plan {
        // One stale partition per line: the tasks of a cluster job.
        for (site, date) in &report.partitions_derived {
            println!("{site}:{date}");
        }
        return Ok(());
    }
    if report.up_to_date {
        println!(
            "formula version {} is already derived from the current log: nothing to do ({} partitions up to date)",
            report.formula_version, report.partitions
        );
        return Ok(());
    }
    println!(
        "derived formula version {}{}: {} of {} partitions (site, day) from {} positions in {:.2} s ({} up to date, {} days indexed):",
        report.formula_version,
        if report.new_formula_set {
            " (new formula set)"
        } else {
            ""
        },
        report.partitions_derived.len(),
        report.partitions,
        report.input_rows,
        report.elapsed_s,
        report.partitions_up_to_date,
        report.track_days_derived,
    );
    for (view, rows, secs) in &report.views {
        println!("  {view:<20} {rows:>10} rows  {secs:>7.2} s");
    }
    Ok(())
}
