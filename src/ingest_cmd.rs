//! `crosswatch ingest` and `crosswatch job run`: flags → the library's ingest options;
//! summaries → text or JSON.

use std::path::{Path, PathBuf};

use anyhow::{Result, bail};
use clap::{Args, Subcommand};
use crosswatch_orchestrate::StoreConfig;
use crosswatch_orchestrate::camera_ingest::{
    DEFAULT_BATCH_FRAMES, DEFAULT_DETECT_EVERY, DetectorChoice, IngestOptions, IngestSummary,
    ingest_camera, parse_start_unix_s,
};
use crosswatch_orchestrate::job::{Job, JobDefaults, JobOutcome};
use crosswatch_orchestrate::site_ingest::{SiteIngestSummary, ingest_site};

use crate::progress::Bar;

const INGEST_BAR: &str = "{spinner} ingesting {msg} [{bar:25}] {pos}/{len} frames {per_sec}";

#[derive(Args, Debug)]
pub struct IngestArgs {
    /// The video file.
    #[arg(required_unless_present = "site")]
    pub video: Option<PathBuf>,
    /// The camera file (TOML: id, site, frame size, fps override, calibration).
    #[arg(long, required_unless_present = "site")]
    pub camera: Option<PathBuf>,
    /// A site file listing several cameras: ingest them all in parallel and fuse them
    /// on the ground plane.
    #[arg(long, conflicts_with_all = ["video", "camera"])]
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
    /// UTC time of the video's first frame: Unix seconds or RFC 3339.
    #[arg(long, default_value = "0")]
    pub start: String,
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

fn options(args: &IngestArgs) -> Result<IngestOptions> {
    Ok(IngestOptions {
        detector: DetectorChoice::from_flags(
            args.model.as_deref(),
            args.ort_lib.as_deref(),
            args.motion_only,
        )?,
        detect_every: args.detect_every,
        fps: args.fps,
        start_unix_s: parse_start_unix_s("--start", &args.start)?,
        batch_frames: args.batch_frames,
        max_frames: args.max_frames,
        seal_every_batches: args.seal_every_batches,
    })
}

pub fn run(config: &StoreConfig, args: &IngestArgs) -> Result<()> {
    let options = options(args)?;
    let bar = Bar::new(INGEST_BAR);
    match (&args.video, &args.camera, &args.site) {
        (Some(video), Some(camera), _) => {
            let summary = ingest_camera(config, video, camera, &options, &bar)?;
            drop(bar);
            print_camera(video, &summary, args.json)
        }
        (_, _, Some(site)) => {
            let summary = ingest_site(config, site, &options, &bar)?;
            drop(bar);
            print_site(&summary, args.json)
        }
        _ => bail!("give a video and --camera, or --site"),
    }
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
