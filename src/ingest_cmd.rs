//! `crosswatch ingest`: one camera's video → checkpointed batches in the event log.
//!
//! The pipeline is deterministic, so a resumed run replays the video from its
//! first frame and writes only the frames after the newest checkpoint: the final
//! event set equals that of an uninterrupted run.

use std::io::Read;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::Args;
use crosswatch_geometry::{CameraFile, LoggedCalibration};
use crosswatch_ingest::decode::DecodedStream;
use crosswatch_ingest::detect::{Detection, Detector};
use crosswatch_ingest::pipeline::{FrameOutput, Pipeline, PipelineParams};
use crosswatch_schema::{
    DetectionEvent, DetectionStage, FrameEvent, NewRun, PixelBox, RunKind, SOFTWARE_VERSION,
    TrackPointEvent, VideoBatch, WorldPointEvent, layout,
};
use crosswatch_store::{RunOutcome, RunState, Store};
use indicatif::{ProgressBar, ProgressStyle};

#[derive(Args, Debug)]
pub struct IngestArgs {
    /// The video file.
    #[arg(required_unless_present = "site")]
    pub video: Option<PathBuf>,
    /// The camera file (TOML: id, site, frame size, fps override, calibration).
    #[arg(long, required_unless_present = "site")]
    pub camera: Option<PathBuf>,
    /// A site file listing several cameras: ingest them all in parallel and fuse them
    /// on the ground plane (see `site_ingest_cmd`).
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
    #[arg(long, default_value_t = 4)]
    pub detect_every: u32,
    /// Decimate to about this many frames per second.
    #[arg(long)]
    pub fps: Option<f64>,
    /// UTC time of the video's first frame: Unix seconds or RFC 3339.
    #[arg(long, default_value = "0")]
    pub start: String,
    /// Frames per committed batch (a checkpoint).
    #[arg(long, default_value_t = 200)]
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

/// sha256 of a file, streamed.
pub(crate) fn file_sha256(path: &Path) -> Result<String> {
    use sha2::{Digest, Sha256};
    let mut file =
        std::fs::File::open(path).with_context(|| format!("{}: cannot open", path.display()))?;
    let mut hasher = Sha256::new();
    let mut buf = vec![0u8; 1 << 20];
    loop {
        let n = file
            .read(&mut buf)
            .with_context(|| format!("{}: cannot read", path.display()))?;
        if n == 0 {
            break;
        }
        hasher.update(&buf[..n]);
    }
    Ok(hex::encode(hasher.finalize()))
}

fn pixel_box(d: &Detection) -> PixelBox {
    PixelBox {
        left_px: f64::from(d.left_px),
        top_px: f64::from(d.top_px),
        width_px: f64::from(d.width_px),
        height_px: f64::from(d.height_px),
    }
}

/// `--start` as Unix seconds, after the checks both ingest forms make on their
/// common arguments.
pub(crate) fn checked_start_unix_s(args: &IngestArgs) -> Result<f64> {
    let start_unix_s = layout::parse_utc_s(&args.start).with_context(|| {
        format!(
            "--start {:?}: expected Unix seconds or RFC 3339 UTC",
            args.start
        )
    })?;
    if args.batch_frames == 0 {
        bail!("--batch-frames must be at least 1");
    }
    Ok(start_unix_s)
}

/// One camera's pipeline parameters from the arguments and its camera file's
/// frame-rate override, validated.
pub(crate) fn pipeline_params(
    args: &IngestArgs,
    fps_override: Option<f64>,
) -> Result<PipelineParams> {
    let mut params = PipelineParams {
        detect_every: args.detect_every,
        ..PipelineParams::default()
    };
    params.decode.fps_override = fps_override;
    params.decode.target_fps = args.fps;
    params.validate()?;
    Ok(params)
}

pub fn run(store_dir: &Path, args: &IngestArgs) -> Result<()> {
    let (Some(video), Some(camera_file)) = (&args.video, &args.camera) else {
        return crate::site_ingest_cmd::run(store_dir, args);
    };
    let camera = CameraFile::load(camera_file)?;
    layout::validate_site_name(&camera.site)
        .with_context(|| format!("{}: site", camera_file.display()))?;
    let start_unix_s = checked_start_unix_s(args)?;
    let params = pipeline_params(args, camera.fps_override)?;

    let detector: Option<Box<dyn Detector + Send>> = match (&args.model, args.motion_only) {
        (Some(model), false) => {
            let ort_lib = args
                .ort_lib
                .as_ref()
                .context("--ort-lib (or CROSSWATCH_ORT_LIB) is needed to run the ONNX detector")?;
            Some(Box::new(params.yolox_detector(ort_lib, model)?))
        }
        _ => None,
    };
    let model_sha256 = match (&args.model, args.motion_only) {
        (Some(model), false) => Some(file_sha256(model)?),
        _ => None,
    };

    // The calibration as a self-contained model, so the log alone can re-project.
    let calibration_json = LoggedCalibration::from_camera_file(&camera)?.to_json();
    // Open the video before anything is logged: an unreadable file (empty, not a
    // video) leaves no run behind.
    let mut stream = DecodedStream::spawn(video, &params.decode)?;
    if (stream.width_px(), stream.height_px()) != (camera.width_px, camera.height_px) {
        bail!(
            "{}: frames are {}×{} px but {} says {}×{}",
            video.display(),
            stream.width_px(),
            stream.height_px(),
            camera_file.display(),
            camera.width_px,
            camera.height_px
        );
    }
    let content_sha256 = file_sha256(video)?;
    let mut store = crate::open_store(store_dir)?;
    let (calibration, _) = store.append_calibration(&camera.site, &camera.id, &calibration_json)?;
    let run_params = serde_json::json!({
        "pipeline": params,
        "model_sha256": model_sha256,
        "calibration_id": calibration.calibration_id,
        "start_unix_s": start_unix_s,
        "max_frames": args.max_frames,
    });
    let run = NewRun {
        kind: RunKind::IngestVideo,
        site: camera.site.clone(),
        camera: Some(camera.id.clone()),
        source_path: video.display().to_string(),
        content_sha256,
        params_json: run_params.to_string(),
        software_version: SOFTWARE_VERSION.to_owned(),
    };
    let (run_id, resume_after) = match store.begin_run(&run)? {
        RunState::Completed { run_id } => {
            // A run killed after its completion was committed and before its seal
            // finished has unsealed rows: seal them now (nothing to do otherwise).
            store.seal()?;
            report(
                args,
                run_id,
                "already ingested with these parameters: nothing added",
                &store,
                None,
            )?;
            return Ok(());
        }
        RunState::New { run_id } => (run_id, None),
        RunState::Incomplete {
            run_id,
            last_frame_index,
            ..
        } => (run_id, last_frame_index),
    };

    let total = match (stream.frame_count(), args.max_frames) {
        (Some(n), Some(m)) => Some(n.min(m)),
        (n, m) => n.or(m),
    };
    let bar = ProgressBar::new(total.unwrap_or(0));
    bar.set_style(
        ProgressStyle::with_template(
            "{spinner} ingesting [{bar:25}] {pos}/{len} frames {per_sec} {msg}",
        )
        .expect("valid template")
        .progress_chars("=> "),
    );
    if let Some(after) = resume_after {
        bar.set_message(format!("(resuming after frame {after})"));
    }

    let mut pipeline = Pipeline::new(detector, params)?;
    let mut batch = VideoBatch::default();
    let started = Instant::now();
    let mut timing = IngestTimes::default();
    let mut processed = 0u64;
    let mut last_index: Option<u64> = None;
    let mut batches_since_seal = 0usize;
    // Turns pipeline outputs into events and commits full batches.
    let mut take = |store: &mut Store,
                    timing: &mut IngestTimes,
                    batch: &mut VideoBatch,
                    outputs: Vec<FrameOutput>|
     -> Result<()> {
        for out in outputs {
            bar.inc(1);
            if resume_after.is_some_and(|after| out.frame_index <= after) {
                continue; // replayed: already in the log
            }
            let t = Instant::now();
            add_frame(
                batch,
                &out,
                start_unix_s,
                &camera,
                calibration.calibration_id,
            )?;
            timing.map_s += t.elapsed().as_secs_f64();
            if batch.frames.len() >= args.batch_frames {
                let t = Instant::now();
                store.append_video_batch(run_id, &std::mem::take(batch))?;
                timing.append_s += t.elapsed().as_secs_f64();
                batches_since_seal += 1;
                if args.seal_every_batches > 0 && batches_since_seal >= args.seal_every_batches {
                    let t = Instant::now();
                    store.seal()?;
                    timing.seal_s += t.elapsed().as_secs_f64();
                    batches_since_seal = 0;
                }
            }
        }
        Ok(())
    };
    let outcome: Result<()> = (|| {
        // A decode error ends the stream; the frames before it still go through the
        // pipeline (which holds up to k of them) and into the log.
        let mut decode_error = None;
        loop {
            let t = Instant::now();
            let next = stream.recv();
            timing.decode_wait_s += t.elapsed().as_secs_f64();
            let frame = match next {
                Ok(Some(frame)) => frame,
                Ok(None) => break,
                Err(e) => {
                    decode_error = Some(e);
                    break;
                }
            };
            if args.max_frames.is_some_and(|m| processed >= m) {
                break;
            }
            last_index = Some(frame.index);
            processed += 1;
            let t = Instant::now();
            let outputs = pipeline.push(frame)?;
            timing.pipeline_s += t.elapsed().as_secs_f64();
            take(&mut store, &mut timing, &mut batch, outputs)?;
        }
        let t = Instant::now();
        let outputs = pipeline.finish()?;
        timing.pipeline_s += t.elapsed().as_secs_f64();
        take(&mut store, &mut timing, &mut batch, outputs)?;
        if let Some(e) = decode_error {
            return Err(e.into());
        }
        // A stream that yields clearly fewer frames than its container announces (1 %
        // and a frame of slack for containers whose count is an estimate) was truncated
        // or is corrupt: the run must not be marked complete.
        let decoded = last_index.map_or(0, |i| i + 1);
        if args.max_frames.is_none()
            && let Some(announced) = stream.frame_count()
            && (decoded as f64) < 0.99 * announced as f64 - 1.0
        {
            bail!(
                "{}: video: decoded {decoded} of the {announced} frames its container announces (truncated or corrupt)",
                video.display()
            );
        }
        Ok(())
    })();
    bar.finish_and_clear();
    // Whatever was processed before a failure is committed; the run stays incomplete.
    let t = Instant::now();
    let flushed = store.append_video_batch(run_id, &std::mem::take(&mut batch));
    timing.append_s += t.elapsed().as_secs_f64();
    timing.stages = Some(pipeline.stage_times());
    match (outcome, flushed) {
        (Ok(()), Ok(_)) => {
            store.finish_run(
                run_id,
                RunOutcome::Completed,
                &format!("{processed} frames"),
            )?;
            let t = Instant::now();
            store.seal()?;
            timing.seal_s += t.elapsed().as_secs_f64();
            timing.total_s = started.elapsed().as_secs_f64();
            let fps = processed as f64 / timing.total_s.max(1e-9);
            report(
                args,
                run_id,
                &format!("ingested ({fps:.1} frames/s)"),
                &store,
                Some(&timing),
            )
        }
        (Err(e), flushed) => {
            flushed?;
            store.finish_run(run_id, RunOutcome::Failed, &format!("{e:#}"))?;
            store.seal()?;
            Err(e.context(format!(
                "run {run_id} is incomplete: the frames before the failure are committed"
            )))
        }
        (Ok(()), Err(e)) => Err(e.into()),
    }
}

/// Where an ingest's wall time went, seconds (printed with `--json`).
#[derive(Debug, Default)]
struct IngestTimes {
    /// Waiting for the decode thread.
    decode_wait_s: f64,
    /// MOG2, tracking and waiting for the detection worker (see `stages`).
    pipeline_s: f64,
    /// Ground mapping and event building.
    map_s: f64,
    /// Committing batches.
    append_s: f64,
    /// Sealing into Parquet.
    seal_s: f64,
    total_s: f64,
    /// The pipeline's own per-stage times.
    stages: Option<crosswatch_ingest::pipeline::StageTimes>,
}

impl IngestTimes {
    fn to_json(&self) -> serde_json::Value {
        serde_json::json!({
            "decode_wait_s": self.decode_wait_s,
            "pipeline_s": self.pipeline_s,
            "map_s": self.map_s,
            "append_s": self.append_s,
            "seal_s": self.seal_s,
            "total_s": self.total_s,
            "pipeline_stages": self.stages.map(|s| s.to_json()),
        })
    }
}

pub(crate) fn add_frame(
    batch: &mut VideoBatch,
    out: &FrameOutput,
    start_unix_s: f64,
    camera: &CameraFile,
    calibration_id: i64,
) -> Result<()> {
    let t_s = start_unix_s + out.t_s;
    batch.frames.push(FrameEvent {
        frame_index: out.frame_index,
        t_s,
    });
    for (stage, list) in [
        (DetectionStage::Raw, &out.detections),
        (DetectionStage::Refined, &out.refined),
    ] {
        for d in list {
            batch.detections.push(DetectionEvent {
                frame_index: out.frame_index,
                stage,
                class: d.class,
                score: f64::from(d.score),
                bbox: pixel_box(d),
            });
        }
    }
    for p in &out.track_points {
        let bbox = PixelBox {
            left_px: f64::from(p.left_px),
            top_px: f64::from(p.top_px),
            width_px: f64::from(p.width_px),
            height_px: f64::from(p.height_px),
        };
        let track_id = p.track_id.to_string();
        let (foot_u_px, foot_v_px) = (f64::from(p.foot_u_px), f64::from(p.foot_v_px));
        let [x_m, y_m] = camera.mapper.pixel_to_ground([foot_u_px, foot_v_px]).with_context(|| {
            format!(
                "{}: the decision point ({foot_u_px:.1}, {foot_v_px:.1}) px of track {track_id} at frame {} does not map to the ground",
                camera.path.display(),
                out.frame_index
            )
        })?;
        batch.track_points.push(TrackPointEvent {
            track_id: track_id.clone(),
            class: p.class,
            frame_index: out.frame_index,
            t_s,
            bbox,
            foot_u_px,
            foot_v_px,
            source: p.source,
        });
        batch.world_points.push(WorldPointEvent {
            track_id,
            t_s,
            x_m,
            y_m,
            sigma: 0.0,
            cameras: camera.id.clone(),
            calibration_id: Some(calibration_id),
        });
    }
    Ok(())
}

fn report(
    args: &IngestArgs,
    run_id: i64,
    what: &str,
    store: &Store,
    timing: Option<&IngestTimes>,
) -> Result<()> {
    let d = store.run_digest(run_id)?;
    if args.json {
        println!(
            "{}",
            serde_json::json!({
                "run_id": run_id, "status": what, "frames": d.frames, "detections": d.detections,
                "track_points": d.track_points, "world_points": d.world_points, "events_sha256": d.sha256,
                "seconds": timing.map(IngestTimes::to_json),
            })
        );
    } else {
        println!(
            "{}: run {run_id} {what}: {} frames, {} detections, {} track points, {} world points",
            args.video.as_deref().unwrap_or(Path::new("")).display(),
            d.frames,
            d.detections,
            d.track_points,
            d.world_points
        );
    }
    Ok(())
}
