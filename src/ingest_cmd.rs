//! `crosswatch ingest` and `crosswatch job run`: flags → the library's ingest options;
//! summaries → text or JSON.

use std::path::{Path, PathBuf};

use anyhow::{Result, bail};
use clap::{Args, Subcommand};
use crosswatch_ingest::stream::{StreamParams, StreamUrl};
use crosswatch_orchestrate::StoreConfig;
use crosswatch_orchestrate::camera_ingest::{
    DEFAULT_BATCH_FRAMES, DEFAULT_DETECT_EVERY, DetectorChoice, IngestOptions, IngestSummary,
    ingest_camera, parse_start_unix_s,
};
use crosswatch_orchestrate::job::{Job, JobDefaults, JobOutcome};
use crosswatch_orchestrate::recordings::{
    RecordingsSummary, StartTimes, ingest_recordings, plan_recordings,
};
use crosswatch_orchestrate::site_ingest::{SiteIngestSummary, ingest_site};
use crosswatch_orchestrate::stream_ingest::{
    DEFAULT_RUN_LENGTH_S, StreamOptions, StreamSummary, ingest_stream,
};
use crosswatch_orchestrate::watch::{WatchOptions, watch_site};
use crosswatch_schema::layout::check_name_pattern;

use crate::progress::Bar;

const INGEST_BAR: &str = "{spinner} ingesting {msg} [{bar:25}] {pos}/{len} frames {per_sec}";

#[derive(Args, Debug)]
pub struct IngestArgs {
    /// The video: one file, several files or globs (quote them: 'recordings/*.mp4') of one
    /// camera, taken in time order; or one live stream URL (rtsp://, http(s)://, udp://).
    #[arg(required_unless_present = "site", value_name = "VIDEO")]
    pub inputs: Vec<String>,
    /// The camera file (TOML: id, site, frame size, fps override, calibration).
    #[arg(long, required_unless_present = "site")]
    pub camera: Option<PathBuf>,
    /// A site file listing several cameras: ingest them all in parallel and fuse them
    /// on the ground plane.
    #[arg(long, conflicts_with_all = ["inputs", "camera"])]
    pub site: Option<PathBuf>,
    /// The ONNX detector; without it (and with --motion-only) detection is by motion.
    #[arg(long, env = "CROSSWATCH_MODEL")]
    pub model: Option<PathBuf>,
    /// Detect by background subtraction only, even when a model is configured.
    #[arg(long)]
    pub motion_only: bool,
    /// ONNX Runtime's shared library (libonnxruntime.so).
    #[arg(long, env = "CROSSWATCH_ORT_LIB")]
    pub ort_lib: Option<PathBuf>,
    /// Detect every k frames, KLT tracking in between.
    #[arg(long, default_value_t = DEFAULT_DETECT_EVERY)]
    pub detect_every: u32,
    /// Decimate to about this many frames per second.
    #[arg(long)]
    pub fps: Option<f64>,
    /// UTC time of the video's first frame: Unix seconds or RFC 3339 (one file).
    #[arg(long, default_value = "0", conflicts_with_all = ["time_from_name", "time_from_metadata", "times"])]
    pub start: String,
    /// Each file's start time from its name, by a pattern of %Y %m %d %H %M %S %f
    /// (UTC), found anywhere in the name: '%Y%m%d_%H%M%S'.
    #[arg(long, value_name = "PATTERN", conflicts_with_all = ["time_from_metadata", "times"])]
    pub time_from_name: Option<String>,
    /// Each file's start time from its container's creation_time (MP4, MOV).
    #[arg(long, conflicts_with = "times")]
    pub time_from_metadata: bool,
    /// Each file's start time from a CSV with columns file (name or path) and start (Unix
    /// seconds or RFC 3339).
    #[arg(long, value_name = "CSV")]
    pub times: Option<PathBuf>,
    /// A live stream: stop after this many runs (hours) are completed; without it, run
    /// until stopped.
    #[arg(long)]
    pub runs: Option<u32>,
    /// A live stream: rewrite this JSON health file about once a second (connected, fps in
    /// and out, lag, last frame time, dropped frames).
    #[arg(long, value_name = "FILE")]
    pub health_file: Option<PathBuf>,
    /// A live stream: longest wait to connect, and for a frame before the connection
    /// counts as lost, seconds.
    #[arg(long, default_value_t = 10.0)]
    pub stream_timeout_s: f64,
    /// A live stream: the length of one run in seconds (runs are UTC hours: 3600). For
    /// tests, which cannot wait hours.
    #[arg(long, default_value_t = DEFAULT_RUN_LENGTH_S, hide = true)]
    pub run_length_s: f64,
    /// Frames per committed batch (a checkpoint).
    #[arg(long, default_value_t = DEFAULT_BATCH_FRAMES)]
    pub batch_frames: usize,
    /// Process at most this many frames (part of the run's parameters).
    #[arg(long)]
    pub max_frames: Option<u64>,
    /// Also seal into Parquet after every this many committed batches, so that queries
    /// see a long recording while it is ingested (0: seal at the end only).
    #[arg(long, default_value_t = 0)]
    pub seal_every_batches: usize,
    /// Print a JSON summary at the end.
    #[arg(long)]
    pub json: bool,
}

#[derive(Args, Debug)]
pub struct WatchArgs {
    /// The site file; every camera has a `stream` URL (rtsp://, http(s)://, udp://).
    pub site: PathBuf,
    /// The ONNX detector; without it (and with --motion-only) detection is by motion.
    #[arg(long, env = "CROSSWATCH_MODEL")]
    pub model: Option<PathBuf>,
    /// Detect by background subtraction only, even when a model is configured.
    #[arg(long)]
    pub motion_only: bool,
    /// ONNX Runtime's shared library (libonnxruntime.so).
    #[arg(long, env = "CROSSWATCH_ORT_LIB")]
    pub ort_lib: Option<PathBuf>,
    /// Detect every k frames, KLT tracking in between.
    #[arg(long, default_value_t = DEFAULT_DETECT_EVERY)]
    pub detect_every: u32,
    /// Keep about this many frames per second of each stream.
    #[arg(long)]
    pub fps: Option<f64>,
    /// Stop after every camera completed this many runs (hours); without it, run until
    /// stopped.
    #[arg(long)]
    pub runs: Option<u32>,
    /// A folder for one JSON health file per camera (`<camera>.json`), rewritten about
    /// once a second.
    #[arg(long, value_name = "DIR")]
    pub health_dir: Option<PathBuf>,
    /// Longest wait to connect, and for a frame before a connection counts as lost,
    /// seconds.
    #[arg(long, default_value_t = 10.0)]
    pub stream_timeout_s: f64,
    /// The length of one run in seconds (runs are UTC hours: 3600). For tests.
    #[arg(long, default_value_t = DEFAULT_RUN_LENGTH_S, hide = true)]
    pub run_length_s: f64,
    /// Frames per committed batch (a checkpoint).
    #[arg(long, default_value_t = DEFAULT_BATCH_FRAMES)]
    pub batch_frames: usize,
    /// Print a JSON summary at the end.
    #[arg(long)]
    pub json: bool,
}

/// `crosswatch watch SITE.toml`.
pub fn watch(config: &StoreConfig, args: &WatchArgs) -> Result<()> {
    let options = IngestOptions {
        detector: DetectorChoice::from_flags(
            args.model.as_deref(),
            args.ort_lib.as_deref(),
            args.motion_only,
        )?,
        detect_every: args.detect_every,
        fps: args.fps,
        start_unix_s: 0.0,
        batch_frames: args.batch_frames,
        max_frames: None,
        seal_every_batches: 0,
    };
    let watch = WatchOptions {
        stream: StreamParams {
            open_timeout_s: args.stream_timeout_s,
            read_timeout_s: args.stream_timeout_s,
            ..StreamParams::default()
        },
        run_length_s: args.run_length_s,
        runs: args.runs,
        health_dir: args.health_dir.clone(),
    };
    let bar = Bar::spinner();
    let summary = watch_site(config, &args.site, &options, &watch, &bar)?;
    drop(bar);
    if args.json {
        println!("{}", serde_json::to_string(&summary)?);
        return Ok(());
    }
    for camera in &summary.cameras {
        print_stream(camera, false)?;
    }
    for f in &summary.fused {
        println!(
            "{}: fused run {} from {} ({}): cameras {}, {} world points, {} merged, {} dropped",
            summary.site,
            f.fused_run_id,
            crosswatch_schema::layout::utc_rfc3339(f.period_start_unix_s),
            if f.added { "added" } else { "already logged" },
            f.cameras.join(", "),
            f.fused_world_points,
            f.merged_tracks,
            f.dropped_tracks
        );
    }
    Ok(())
}

#[derive(Subcommand, Debug)]
pub enum JobCommand {
    /// Run the job a `job.toml` describes.
    Run {
        /// The job manifest.
        job: PathBuf,
        /// The ONNX detector, when the job's parameters name none.
        #[arg(long, env = "CROSSWATCH_MODEL")]
        model: Option<PathBuf>,
        /// ONNX Runtime's shared library, when the job's parameters name none.
        #[arg(long, env = "CROSSWATCH_ORT_LIB")]
        ort_lib: Option<PathBuf>,
    },
}

/// The library's options; `start_times` from [`start_times`] (each file's own start
/// unless `--start` gave one).
fn options(args: &IngestArgs, start_times: &StartTimes) -> Result<IngestOptions> {
    Ok(IngestOptions {
        detector: DetectorChoice::from_flags(
            args.model.as_deref(),
            args.ort_lib.as_deref(),
            args.motion_only,
        )?,
        detect_every: args.detect_every,
        fps: args.fps,
        start_unix_s: match start_times {
            StartTimes::Given(t) => *t,
            _ => 0.0, // each file's own
        },
        batch_frames: args.batch_frames,
        max_frames: args.max_frames,
        seal_every_batches: args.seal_every_batches,
    })
}

fn start_times(args: &IngestArgs) -> Result<StartTimes> {
    Ok(if let Some(pattern) = &args.time_from_name {
        if let Some(problem) = check_name_pattern(pattern) {
            bail!("--time-from-name {pattern:?}: {problem}");
        }
        StartTimes::FromName(pattern.clone())
    } else if args.time_from_metadata {
        StartTimes::FromContainer
    } else if let Some(csv) = &args.times {
        StartTimes::FromCsv(csv.clone())
    } else {
        StartTimes::Given(parse_start_unix_s("--start", &args.start)?)
    })
}

pub fn run(config: &StoreConfig, args: &IngestArgs) -> Result<()> {
    let start_times = start_times(args)?;
    let options = options(args, &start_times)?;
    if let Some(site) = &args.site {
        if !matches!(start_times, StartTimes::Given(_)) {
            bail!(
                "--time-from-name, --time-from-metadata and --times time a camera's files; with --site, give --start"
            );
        }
        let bar = Bar::new(INGEST_BAR);
        let summary = ingest_site(config, site, &options, &bar)?;
        drop(bar);
        return print_site(&summary, args.json);
    }
    let Some(camera) = &args.camera else {
        bail!("give a video and --camera, or --site");
    };
    if args.inputs.iter().any(|i| StreamUrl::is_url(i)) {
        let [url] = args.inputs.as_slice() else {
            bail!("a live stream is ingested alone: give one URL, one ingest per camera");
        };
        let stream_options = StreamOptions {
            stream: StreamParams {
                open_timeout_s: args.stream_timeout_s,
                read_timeout_s: args.stream_timeout_s,
                ..StreamParams::default()
            },
            run_length_s: args.run_length_s,
            runs: args.runs,
            health_file: args.health_file.clone(),
        };
        let bar = Bar::spinner();
        let summary = ingest_stream(config, url, camera, &options, &stream_options, &bar)?;
        drop(bar);
        return print_stream(&summary, args.json);
    }
    let timeline = plan_recordings(&args.inputs, &start_times)?;
    let bar = Bar::new(INGEST_BAR);
    if let ([one], StartTimes::Given(_)) = (timeline.recordings.as_slice(), &start_times) {
        let summary = ingest_camera(config, &one.path, camera, &options, &bar)?;
        drop(bar);
        return print_camera(&one.path, &summary, args.json);
    }
    let summary = ingest_recordings(config, &timeline, camera, &options, &bar)?;
    drop(bar);
    print_recordings(&summary, args.json)
}

fn print_recordings(s: &RecordingsSummary, json: bool) -> Result<()> {
    if json {
        println!("{}", serde_json::to_string(s)?);
        return Ok(());
    }
    for f in &s.files {
        print_camera(&f.path, &f.ingest, false)?;
    }
    for g in &s.gaps {
        println!(
            "gap of {:.2} s between {} and {}",
            g.seconds,
            g.after.display(),
            g.before.display()
        );
    }
    for o in &s.overlaps {
        println!(
            "overlap of {:.2} s: {} starts before {} ends",
            -o.seconds,
            o.before.display(),
            o.after.display()
        );
    }
    let frames: u64 = s.files.iter().map(|f| f.ingest.frames).sum();
    println!(
        "{} files, {frames} frames, {} gaps, {} overlaps",
        s.files.len(),
        s.gaps.len(),
        s.overlaps.len()
    );
    Ok(())
}

fn print_stream(s: &StreamSummary, json: bool) -> Result<()> {
    if json {
        println!("{}", serde_json::to_string(s)?);
        return Ok(());
    }
    for r in &s.runs {
        println!(
            "{}: run {} from {} {}: {} frames, {} track points, {} dropped",
            s.url,
            r.run_id,
            crosswatch_schema::layout::utc_rfc3339(r.period_start_unix_s),
            if r.completed {
                "completed"
            } else {
                "incomplete (resumable)"
            },
            r.frames,
            r.track_points,
            r.frames_dropped
        );
    }
    println!(
        "{}: {} runs, {} gaps, {} frames received, {} dropped, {} reconnects",
        s.url,
        s.runs.len(),
        s.gaps,
        s.health.frames_received,
        s.health.frames_dropped,
        s.health.reconnects
    );
    Ok(())
}

fn print_camera(video: &Path, s: &IngestSummary, json: bool) -> Result<()> {
    if json {
        println!("{}", serde_json::to_string(s)?);
    } else {
        println!(
            "{}: run {} {}: {} frames, {} detections, {} track points, {} world points",
            video.display(),
            s.run_id,
            s.status,
            s.frames,
            s.detections,
            s.track_points,
            s.world_points
        );
    }
    Ok(())
}

fn print_site(s: &SiteIngestSummary, json: bool) -> Result<()> {
    if json {
        println!("{}", serde_json::to_string(s)?);
        return Ok(());
    }
    for c in &s.cameras {
        println!(
            "camera {}: run {}: {} frames, {} track points, {} world points{}",
            c.camera,
            c.run_id,
            c.frames,
            c.track_points,
            c.world_points,
            if c.unmappable_points > 0 || c.unfused_boxes > 0 {
                format!(
                    "; {} track points and {} boxes to fuse left out (their decision point does not map to the ground)",
                    c.unmappable_points, c.unfused_boxes
                )
            } else {
                String::new()
            }
        );
    }
    println!(
        "fused: run {} {}: {} objects, {} world points{}",
        s.fused_run_id,
        if s.added {
            "ingested"
        } else {
            "already in the log: nothing added"
        },
        s.fused_objects,
        s.fused_world_points,
        if s.merged_tracks + s.dropped_tracks > 0 {
            format!(
                " ({} tracks merged: one road user's views split in two; {} dropped: the other cameras did not see them)",
                s.merged_tracks, s.dropped_tracks
            )
        } else {
            String::new()
        }
    );
    Ok(())
}

/// `job run`: `config` carries the object-store options (and `--dataset-url`, which
/// must then be the job's).
pub fn job(config: &StoreConfig, cmd: &JobCommand) -> Result<()> {
    let JobCommand::Run {
        job,
        model,
        ort_lib,
    } = cmd;
    let spec = Job::load(job)?;
    if let Some(given) = &config.dataset_url
        && given != &spec.dataset_url
    {
        bail!(
            "--dataset-url {given} and the job's dataset_url {} differ",
            spec.dataset_url
        );
    }
    let defaults = JobDefaults {
        model: model.clone(),
        ort_lib: ort_lib.clone(),
    };
    let bar = Bar::new(INGEST_BAR);
    let outcome = spec.run(config, &defaults, &bar)?;
    drop(bar);
    match outcome {
        JobOutcome::Imported(done) => {
            for (input, s) in spec.inputs.iter().zip(&done) {
                crate::print_import(input, s);
            }
        }
        JobOutcome::Ingested(done) => {
            for (input, s) in spec.inputs.iter().zip(&done) {
                print_camera(input, s, false)?;
            }
        }
    }
    println!(
        "job {} done: {} input(s) sealed into {}",
        job.display(),
        spec.inputs.len(),
        spec.dataset_url
    );
    Ok(())
}
