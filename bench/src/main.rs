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
