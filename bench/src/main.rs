//! `crosswatch-bench`: the performance targets, measured. Each subcommand prints a
//! table (or JSON) and keeps a JSON record under `bench/results/`; nothing here is
//! asserted, and the product binary does not carry it. `scripts/bench.sh` runs it from
//! the release build.

mod dashboard;
mod days;
mod derive;
mod duckdb;
mod ingest;
mod multiview;
mod planner;
mod record;
mod soak;
mod streams;
mod webdriver;

use std::path::PathBuf;

use anyhow::Result;
use clap::{Args, Parser, Subcommand};

#[derive(Parser, Debug)]
#[command(
    name = "crosswatch-bench",
    version,
    about = "crosswatch's benchmarks: derive and the log on generated scenes, and video ingest"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// The log's append rate next to raw SQLite, sealing, derive per view, the planner
    /// query cold and hot, and the speeds view against DuckDB, on generated scenes.
    Derive(derive::DeriveBenchArgs),
    /// Partitioned derivation over a long store: a short and a long store derived
    /// whole (wall time against linear, peak RSS), a day added, a formula change,
    /// planner queries over the period, bytes per position.
    Days(days::DaysBenchArgs),
    /// The dashboard's page render times in headless Chromium, on the PETS store and
    /// on the busy junction over many days, first showing and hot.
    Dashboard(dashboard::DashboardBenchArgs),
    /// Where video ingest time goes: decode only, detection, the full pipeline at
    /// k = 1, 4, 8, and two parallel streams at k = 4, as ratios to decoding.
    Ingest(IngestBenchArgs),
    Multiview(multiview::MultiviewBenchArgs),
    /// Several camera streams at once, end to end (decode, k = 4 pipeline with YOLOX):
    /// total frames/s as a ratio to one stream's decoding, and peak RSS per stream.
    Streams(StreamsBenchArgs),
    /// `crosswatch watch` of a live site (a local RTSP server) for a long time: slopes of
    /// RSS and open files, frames dropped, the log checked at the end.
    Soak(SoakBenchArgs),
}

#[derive(Args, Debug)]
struct SoakBenchArgs {
    /// The video the RTSP server serves (looped to outlast the soak).
    video: PathBuf,
    /// The folder of the PETS 2009 Tsai calibrations (View_001.xml, …).
    #[arg(long)]
    calibrations: PathBuf,
    /// The ONNX detector.
    #[arg(long, env = "CROSSWATCH_MODEL")]
    model: Option<PathBuf>,
    /// ONNX Runtime's shared library.
    #[arg(long, env = "CROSSWATCH_ORT_LIB")]
    ort_lib: Option<PathBuf>,
    /// Cameras of the site (all on the one stream).
    #[arg(long, default_value_t = 4)]
    cameras: usize,
    /// Length of the soak.
    #[arg(long, default_value_t = 30.0)]
    minutes: f64,
    /// Seconds between samples.
    #[arg(long, default_value_t = 10.0)]
    sample_s: f64,
    /// Length of one run (the watch's hidden --run-length-s).
    #[arg(long, default_value_t = 300)]
    run_length_s: u32,
    /// The crosswatch binary (default: beside this one).
    #[arg(long)]
    crosswatch: Option<PathBuf>,
    /// Print the result as JSON instead of a table.
    #[arg(long)]
    json: bool,
    /// Where to keep the JSON record of this run.
    #[arg(long, default_value = "bench/results")]
    results: PathBuf,
}

#[derive(Args, Debug)]
struct StreamsBenchArgs {
    /// The video each stream decodes.
    video: PathBuf,
    /// The ONNX detector.
    #[arg(long, env = "CROSSWATCH_MODEL")]
    model: Option<PathBuf>,
    /// ONNX Runtime's shared library.
    #[arg(long, env = "CROSSWATCH_ORT_LIB")]
    ort_lib: Option<PathBuf>,
    /// Parallel streams.
    #[arg(long, default_value_t = 4)]
    streams: usize,
    /// Worker threads of the shared configuration (default: the cores).
    #[arg(long)]
    workers: Option<usize>,
    /// Frames per stream.
    #[arg(long, default_value_t = 600)]
    frames: usize,
    /// Print the result as JSON instead of a table.
    #[arg(long)]
    json: bool,
    /// Where to keep the JSON record of this run.
    #[arg(long, default_value = "bench/results")]
    results: PathBuf,
}

#[derive(Args, Debug)]
struct IngestBenchArgs {
    /// The video.
    video: PathBuf,
    /// The ONNX detector.
    #[arg(long, env = "CROSSWATCH_MODEL")]
    model: Option<PathBuf>,
    /// ONNX Runtime's shared library.
    #[arg(long, env = "CROSSWATCH_ORT_LIB")]
    ort_lib: Option<PathBuf>,
    /// Frames per measurement.
    #[arg(long, default_value_t = 300)]
    frames: usize,
    /// Print the result as JSON instead of a table.
    #[arg(long)]
    json: bool,
    /// Where to keep the JSON record of this run.
    #[arg(long, default_value = "bench/results")]
    results: PathBuf,
}

fn main() -> std::process::ExitCode {
    match run(Cli::parse()) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Derive(args) => derive::run(&args),
        Command::Days(args) => days::run(&args),
        Command::Dashboard(args) => dashboard::run(&args),
        Command::Multiview(args) => multiview::run(&args),
        Command::Soak(a) => soak::run(&soak::SoakBench {
            video: &a.video,
            calibrations: &a.calibrations,
            model: a.model.as_deref(),
            ort_lib: a.ort_lib.as_deref(),
            cameras: a.cameras,
            minutes: a.minutes,
            sample_s: a.sample_s,
            run_length_s: a.run_length_s,
            crosswatch: a.crosswatch.as_deref(),
            json: a.json,
            results: &a.results,
        }),
        Command::Streams(a) => streams::run(&streams::StreamsBench {
            video: &a.video,
            model: a.model.as_deref(),
            ort_lib: a.ort_lib.as_deref(),
            streams: a.streams,
            workers: a
                .workers
                .unwrap_or_else(|| std::thread::available_parallelism().map_or(2, |c| c.get())),
            frames: a.frames,
            json: a.json,
            results: &a.results,
        }),
        Command::Ingest(a) => ingest::run(
            &a.video,
            a.model.as_deref(),
            a.ort_lib.as_deref(),
            a.frames,
            a.json,
            &a.results,
        ),
    }
}
