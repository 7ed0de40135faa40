//! One camera's video → checkpointed batches in the event log.
//!
//! The pipeline is deterministic, so a resumed run replays the video from its
//! first frame and writes only the frames after the newest checkpoint: the final
//! event set equals that of an uninterrupted run.

use std::io::Read;
use std::path::{Path, PathBuf};
use std::time::Instant;

use crosswatch_geometry::{CameraFile, LoggedCalibration};
use crosswatch_ingest::decode::DecodedStream;
use crosswatch_ingest::detect::{Detection, Detector};
use crosswatch_ingest::pipeline::{FrameOutput, Pipeline, PipelineParams, StageTimes};
use crosswatch_ingest::video::{DecodeHealth, DecodeVerdict};
use crosswatch_schema::{
    DetectionEvent, DetectionStage, FrameEvent, NewRun, PixelBox, RunKind, SOFTWARE_VERSION,
    TrackPointEvent, VideoBatch, WorldPointEvent, layout,
};
use crosswatch_store::{DecodeHealthRecord, RunOutcome, RunState, Store};
use serde::Serialize;

use crate::error::{Context, OrchestrateError, Result, invalid};
use crate::progress::Progress;
use crate::store_config::StoreConfig;

/// Which detector finds road users on detection frames.
#[derive(Debug, Clone, PartialEq)]
pub enum DetectorChoice {
    /// Background subtraction only.
    Motion,
    /// YOLOX through ONNX Runtime.
    Yolox { model: PathBuf, ort_lib: PathBuf },
}

impl DetectorChoice {
    /// The detector the `--model`, `--ort-lib` and `--motion-only` flags (or a job's
    /// parameters of those names) ask for.
    pub fn from_flags(
        model: Option<&Path>,
        ort_lib: Option<&Path>,
        motion_only: bool,
    ) -> Result<DetectorChoice> {
        match (model, motion_only) {
            (Some(model), false) => {
                let Some(ort_lib) = ort_lib else {
                    return invalid(
                        "--ort-lib (or CROSSWATCH_ORT_LIB) is needed to run the ONNX detector",
                    );
                };
                Ok(DetectorChoice::Yolox {
                    model: model.to_owned(),
                    ort_lib: ort_lib.to_owned(),
                })
            }
            _ => Ok(DetectorChoice::Motion),
        }
    }

    /// A fresh detector (`None`: the pipeline's motion detector).
    pub(crate) fn build(
        &self,
        params: &PipelineParams,
    ) -> Result<Option<Box<dyn Detector + Send>>> {
        Ok(match self {
            DetectorChoice::Motion => None,
            DetectorChoice::Yolox { model, ort_lib } => {
                Some(Box::new(params.yolox_detector(ort_lib, model)?))
            }
        })
    }

    /// The model file's sha256 (part of the run's identity); `None` for motion.
    pub(crate) fn model_sha256(&self) -> Result<Option<String>> {
        match self {
            DetectorChoice::Motion => Ok(None),
            DetectorChoice::Yolox { model, .. } => file_sha256(model).map(Some),
        }
    }
}

/// The build a video run is made by: crosswatch, OpenCV, ONNX Runtime (with a model)
/// and the model's sha256, as JSON. A run is resumed only by the build that began it
/// (`Store::begin_run`), so that one run never mixes two pipelines.
pub(crate) fn build_json(model_sha256: Option<&str>) -> Result<String> {
    let build = serde_json::json!({
        "crosswatch": SOFTWARE_VERSION,
        "opencv": crosswatch_ingest::opencv_version(),
        "onnxruntime": crosswatch_ingest::detect::onnxruntime_build(),
        "model_sha256": model_sha256,
    });
    Ok(build.to_string())
}

/// Detection frames every this many frames, unless told otherwise.
pub const DEFAULT_DETECT_EVERY: u32 = 4;
/// Frames per committed batch, unless told otherwise.
pub const DEFAULT_BATCH_FRAMES: usize = 200;

/// How a video is ingested: what `crosswatch ingest` takes besides its inputs.
#[derive(Debug, Clone)]
pub struct IngestOptions {
    pub detector: DetectorChoice,
    /// Detect every k frames, KLT tracking in between.
    pub detect_every: u32,
    /// Decimate to about this many frames per second.
    pub fps: Option<f64>,
    /// UTC time of the video's first frame, Unix seconds.
    pub start_unix_s: f64,
    /// Frames per committed batch (a checkpoint); at least 1.
    pub batch_frames: usize,
    /// Process at most this many frames (part of the run's parameters).
    pub max_frames: Option<u64>,
    /// Also seal after every this many committed batches (0: at the end only).
    pub seal_every_batches: usize,
}

impl IngestOptions {
    fn validate(&self) -> Result<()> {
        if self.batch_frames == 0 {
            return invalid("--batch-frames must be at least 1");
        }
        Ok(())
    }

    /// One camera's pipeline parameters, with its camera file's frame-rate override,
    /// validated.
    pub(crate) fn pipeline_params(&self, fps_override: Option<f64>) -> Result<PipelineParams> {
        let mut params = PipelineParams {
            detect_every: self.detect_every,
            ..PipelineParams::default()
        };
        params.decode.fps_override = fps_override;
        params.decode.target_fps = self.fps;
        params.validate()?;
        Ok(params)
    }
}

/// `value` of the flag (or job key) `flag` as Unix seconds: Unix seconds or RFC 3339.
/// Refused before anything is logged when outside the log's range
/// (`layout::UTC_RANGE_S`).
pub fn parse_start_unix_s(flag: &str, value: &str) -> Result<f64> {
    let start_unix_s = layout::parse_utc_s(value).with_context(|| {
        format!("{flag} {value:?}: expected Unix seconds or RFC 3339 UTC (2009-03-31T12:00:00Z)")
    })?;
    match layout::utc_range_problem(start_unix_s) {
        Some(problem) => invalid(format!("{flag} {value:?}: {problem}")),
        None => Ok(start_unix_s),
    }
}

/// sha256 of a file, streamed.
pub fn file_sha256(path: &Path) -> Result<String> {
    use sha2::{Digest, Sha256};
    let io = |what| {
        move |source| OrchestrateError::Io {
            path: path.to_owned(),
            what,
            source,
        }
    };
    let mut file = std::fs::File::open(path).map_err(io("cannot open"))?;
    let mut hasher = Sha256::new();
    let mut buf = vec![0u8; 1 << 20];
    loop {
        let n = file.read(&mut buf).map_err(io("cannot read"))?;
        if n == 0 {
            break;
        }
        hasher.update(&buf[..n]);
    }
    Ok(hex::encode(hasher.finalize()))
}

/// The run parameters of one camera's video run: the one place they are written, so
/// that `ingest VIDEO --camera F` and that camera of `ingest --site` are the same run.
#[derive(Debug, Serialize)]
pub(crate) struct VideoRunParams<'a> {
    pub pipeline: &'a PipelineParams,
    pub model_sha256: Option<&'a str>,
    pub calibration_id: i64,
    pub start_unix_s: f64,
    pub max_frames: Option<u64>,
}

impl VideoRunParams<'_> {
    /// The video run of camera `camera` at `site` with these parameters.
    pub(crate) fn run(&self, site: &str, camera: &str, video: &Path) -> Result<NewRun> {
        Ok(NewRun {
            kind: RunKind::IngestVideo,
            site: site.to_owned(),
            camera: Some(camera.to_owned()),
            source_path: video.display().to_string(),
            content_sha256: file_sha256(video)?,
            params_json: params_json(self)?,
            software_version: SOFTWARE_VERSION.to_owned(),
        })
    }
}

/// Run parameters as the run key hashes them: a JSON value's text (object keys in
/// serde_json's map order), the same bytes for the same parameters in every release.
/// A run is identified by the calibration it started with: after `calibrate add` (or an
/// edited camera file) the same video and parameters resume, or find complete, the run
/// begun under an earlier calibration of the camera, instead of logging its frames a
/// second time. Its remaining batches are mapped with the new calibration, and the next
/// derive re-projects the earlier ones. Returns that earlier run, or `run` itself.
/// `params_json_under(calibration_id)` is the run's parameters under another calibration.
pub(crate) fn run_begun_under_an_earlier_calibration(
    store: &Store,
    site: &str,
    camera_id: &str,
    current_calibration_id: i64,
    run: NewRun,
    params_json_under: impl Fn(i64) -> Result<String>,
) -> Result<NewRun> {
    for earlier in store.calibrations(site, camera_id)? {
        if earlier.calibration_id == current_calibration_id {
            continue;
        }
        let candidate = NewRun {
            params_json: params_json_under(earlier.calibration_id)?,
            ..run.clone()
        };
        if store.has_run_key(&candidate.run_key())? {
            return Ok(candidate);
        }
    }
    Ok(run)
}

pub(crate) fn params_json(params: &impl Serialize) -> Result<String> {
    serde_json::to_value(params)
        .map(|v| v.to_string())
        .map_err(|e| OrchestrateError::Internal(format!("run parameters: {e}")))
}

/// Where an ingest's wall time went, seconds.
#[derive(Debug, Default, Clone, Serialize)]
pub struct IngestTimes {
    /// Waiting for the decode thread.
    pub decode_wait_s: f64,
    /// MOG2, tracking and waiting for the detection worker (see `pipeline_stages`).
    pub pipeline_s: f64,
    /// Ground mapping and event building.
    pub map_s: f64,
    /// Committing batches.
    pub append_s: f64,
    /// Sealing into Parquet.
    pub seal_s: f64,
    pub total_s: f64,
    /// The pipeline's own per-stage times.
    #[serde(serialize_with = "stage_times_json")]
    pub pipeline_stages: Option<StageTimes>,
}

fn stage_times_json<S: serde::Serializer>(
    stages: &Option<StageTimes>,
    serializer: S,
) -> std::result::Result<S::Ok, S::Error> {
    stages.map(|s| s.to_json()).serialize(serializer)
}

/// What one camera's ingest logged.
#[derive(Debug, Clone, Serialize)]
pub struct IngestSummary {
    pub run_id: i64,
    /// `ingested (… frames/s)`, or why nothing was added.
    pub status: String,
    pub frames: u64,
    pub detections: u64,
    pub track_points: u64,
    pub world_points: u64,
    /// Track points this ingest left out because their decision point does not map to
    /// the ground (above the horizon, behind the camera).
    pub unmappable_points: u64,
    /// sha256 over the run's events (equal for equal event sets in any store).
    pub events_sha256: String,
    /// `None` when nothing was processed.
    pub seconds: Option<IngestTimes>,
}

impl IngestSummary {
    fn of(
        store: &Store,
        run_id: i64,
        status: String,
        seconds: Option<IngestTimes>,
        unmappable_points: u64,
    ) -> Result<Self> {
        let d = store.run_digest(run_id)?;
        Ok(IngestSummary {
            run_id,
            status,
            frames: d.frames,
            detections: d.detections,
            track_points: d.track_points,
            world_points: d.world_points,
            unmappable_points,
            events_sha256: d.sha256,
            seconds,
        })
    }
}

/// Ingests `video` seen by the camera of `camera_file` into the store.
pub fn ingest_camera(
    config: &StoreConfig,
    video: &Path,
    camera_file: &Path,
    options: &IngestOptions,
    progress: &dyn Progress,
) -> Result<IngestSummary> {
    let camera = CameraFile::load(camera_file)?;
    check_names(&camera)?;
    options.validate()?;
    let params = options.pipeline_params(camera.fps_override)?;
    let detector = options.detector.build(&params)?;
    let model_sha256 = options.detector.model_sha256()?;

    // The calibration as a self-contained model, so the log alone can re-project.
    let calibration_json = LoggedCalibration::from_camera_file(&camera)?.to_json();
    // Open the video before anything is logged: an unreadable file (empty, not a
    // video) leaves no run behind.
    let mut stream = DecodedStream::spawn(video, &params.decode)?;
    check_frame_size(
        video.display(),
        (stream.width_px(), stream.height_px()),
        &camera,
    )?;
    let mut store = config.open()?;
    let (calibration, _) = store.append_calibration(&camera.site, &camera.id, &calibration_json)?;
    let run_params = |calibration_id| VideoRunParams {
        pipeline: &params,
        model_sha256: model_sha256.as_deref(),
        calibration_id,
        start_unix_s: options.start_unix_s,
        max_frames: options.max_frames,
    };
    let run = run_params(calibration.calibration_id).run(&camera.site, &camera.id, video)?;
    let run = run_begun_under_an_earlier_calibration(
        &store,
        &camera.site,
        &camera.id,
        calibration.calibration_id,
        run,
        |id| params_json(&run_params(id)),
    )?;
    let (run_id, resume_after) =
        match store.begin_run(&run, &build_json(model_sha256.as_deref())?)? {
            RunState::Completed { run_id } => {
                // A run killed after its completion was committed and before its seal
                // finished has unsealed rows: seal them now (nothing to do otherwise).
                store.seal()?;
                return IngestSummary::of(
                    &store,
                    run_id,
                    "already ingested with these parameters: nothing added".into(),
                    None,
                    0,
                );
            }
            RunState::New { run_id } => (run_id, None),
            RunState::Incomplete {
                run_id,
                last_frame_index,
                ..
            } => (run_id, last_frame_index),
        };

    let total = match (stream.frame_count(), options.max_frames) {
        (Some(n), Some(m)) => Some(n.min(m)),
        (n, m) => n.or(m),
    };
    progress.set_total(total);
    if let Some(after) = resume_after {
        progress.message(&format!("(resuming after frame {after})"));
    }

    let mut pipeline = Pipeline::new(detector, params)?;
    let mut batch = VideoBatch::default();
    let started = Instant::now();
    let mut timing = IngestTimes::default();
    let mut processed = 0u64;
    let mut decode_health = None;
    let mut batches_since_seal = 0usize;
    let mut unmappable_points = 0u64;
    // Turns pipeline outputs into events and commits full batches.
    let mut take = |store: &mut Store,
                    timing: &mut IngestTimes,
                    batch: &mut VideoBatch,
                    outputs: Vec<FrameOutput>|
     -> Result<()> {
        for out in outputs {
            progress.advance(1);
            if resume_after.is_some_and(|after| out.frame_index <= after) {
                continue; // replayed: already in the log
            }
            let t = Instant::now();
            unmappable_points += add_frame(
                batch,
                &out,
                options.start_unix_s,
                &camera,
                calibration.calibration_id,
                "",
            );
            timing.map_s += t.elapsed().as_secs_f64();
            if batch.frames.len() >= options.batch_frames {
                let t = Instant::now();
                store.append_video_batch(run_id, &std::mem::take(batch))?;
                timing.append_s += t.elapsed().as_secs_f64();
                batches_since_seal += 1;
                if options.seal_every_batches > 0
                    && batches_since_seal >= options.seal_every_batches
                {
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
            if options.max_frames.is_some_and(|m| processed >= m) {
                break;
            }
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
        // The end of the stream, judged: a file cut short or damaged must not be marked
        // complete, with or without --max-frames; a header that overcounts is noted.
        let health = stream.finish()?;
        let checked = health.check(video);
        decode_health = Some(health);
        checked?;
        Ok(())
    })();
    progress.finish();
    // Whatever was processed before a failure is committed; the run stays incomplete.
    let t = Instant::now();
    let flushed = store.append_video_batch(run_id, &std::mem::take(&mut batch));
    timing.append_s += t.elapsed().as_secs_f64();
    timing.pipeline_stages = Some(pipeline.stage_times());
    if let Some(health) = &decode_health {
        store.record_decode_health(run_id, &decode_record(health))?;
    }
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
            let mut message = format!("ingested ({fps:.1} frames/s)");
            if let Some(h) = decode_health.filter(|h| h.verdict == DecodeVerdict::HeaderEstimate) {
                message.push_str(&format!(
                    "; its container announces {} frames and holds them all as packets, a decoder shows {} (the header overcounts)",
                    h.frames_announced.unwrap_or(0),
                    h.frames_decoded
                ));
            }
            if unmappable_points > 0 {
                message.push_str(&format!(
                    "; {unmappable_points} track points left out: their decision point does not map to the ground of {} (above its horizon or behind the camera)",
                    camera.path.display()
                ));
            }
            IngestSummary::of(&store, run_id, message, Some(timing), unmappable_points)
        }
        (Err(e), flushed) => {
            flushed?;
            store.finish_run(run_id, RunOutcome::Failed, &error_chain(&e))?;
            store.seal()?;
            Err(e.context(format!(
                "run {run_id} is incomplete: the frames before the failure are committed"
            )))
        }
        (Ok(()), Err(e)) => Err(e.into()),
    }
}

/// The log's record of a decode's health.
pub(crate) fn decode_record(health: &DecodeHealth) -> DecodeHealthRecord {
    DecodeHealthRecord {
        frames_announced: health.frames_announced,
        frames_decoded: health.frames_decoded,
        packets_demuxed: health.packets_demuxed,
        timestamps_repaired: health.timestamps_repaired,
        verdict: match health.verdict {
            DecodeVerdict::Whole => "whole",
            DecodeVerdict::HeaderEstimate => "header_estimate",
            DecodeVerdict::Truncated => "truncated",
            DecodeVerdict::Stopped => "stopped",
        },
    }
}

/// Refuses a camera file whose site or camera id cannot name a partition of the
/// dataset, naming the file, before a job logs anything (the store refuses such a
/// name too, but a site ingest must refuse it before its first camera is logged).
pub(crate) fn check_names(camera: &CameraFile) -> Result<()> {
    layout::validate_site_name(&camera.site)
        .with_context(|| format!("{}: site", camera.path.display()))?;
    layout::camera_partition(Some(&camera.id))
        .with_context(|| format!("{}: id", camera.path.display()))?;
    Ok(())
}

/// Refuses a video (a file or a stream, `source`) whose frames are `size_px` (width,
/// height) when its camera file was calibrated for another size.
pub(crate) fn check_frame_size(
    source: impl std::fmt::Display,
    size_px: (u32, u32),
    camera: &CameraFile,
) -> Result<()> {
    if size_px != (camera.width_px, camera.height_px) {
        return invalid(format!(
            "{source}: frames are {}×{} px but {} says {}×{}",
            size_px.0,
            size_px.1,
            camera.path.display(),
            camera.width_px,
            camera.height_px
        ));
    }
    Ok(())
}

/// An error and its sources on one line, `a: b: c` (as a run's outcome records it).
pub(crate) fn error_chain(e: &OrchestrateError) -> String {
    let mut text = e.to_string();
    let mut source = std::error::Error::source(e);
    while let Some(s) = source {
        text.push_str(": ");
        text.push_str(&s.to_string());
        source = s.source();
    }
    text
}

fn pixel_box(d: &Detection) -> PixelBox {
    PixelBox {
        left_px: f64::from(d.left_px),
        top_px: f64::from(d.top_px),
        width_px: f64::from(d.width_px),
        height_px: f64::from(d.height_px),
    }
}

/// One processed frame as events of a video batch: the frame, its raw and refined
/// detections, its track points and their world points (through the camera's
/// calibration `calibration_id`). A track point whose decision point does not map to
/// the ground (above the horizon, behind the camera) is left out, with its world
/// point: one such box never ends a run. Returns how many were left out. Track ids are
/// the tracker's, after `track_prefix` (a live stream's segment: a new pipeline's ids
/// must not name an earlier segment's objects).
pub(crate) fn add_frame(
    batch: &mut VideoBatch,
    out: &FrameOutput,
    start_unix_s: f64,
    camera: &CameraFile,
    calibration_id: i64,
    track_prefix: &str,
) -> u64 {
    let mut unmappable = 0;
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
        let track_id = format!("{track_prefix}{}", p.track_id);
        let (foot_u_px, foot_v_px) = (f64::from(p.foot_u_px), f64::from(p.foot_v_px));
        let Ok([x_m, y_m]) = camera
            .mapper
            .footprint_centre_m([foot_u_px, foot_v_px], p.class.footprint_half_depth_m())
        else {
            unmappable += 1;
            continue;
        };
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
    unmappable
}

#[cfg(test)]
mod tests {
    use super::*;
    use crosswatch_ingest::track::TrackPoint;

    fn point(track_id: u64, foot_v_px: f32) -> TrackPoint {
        TrackPoint {
            track_id,
            class: crosswatch_schema::RoadUserClass::Pedestrian,
            left_px: 370.0,
            top_px: foot_v_px - 80.0,
            width_px: 30.0,
            height_px: 80.0,
            foot_u_px: 385.0,
            foot_v_px,
            source: crosswatch_schema::PointSource::Cnn,
        }
    }

    /// A box whose decision point lies above the horizon (PETS View 001: far above
    /// the frame) is left out and counted; the others of its frame are logged.
    #[test]
    fn an_unmappable_track_point_is_left_out_and_counted_not_fatal() {
        let camera = CameraFile::load(
            Path::new(env!("CARGO_MANIFEST_DIR")).join("../examples/pets2009/view001.toml"),
        )
        .expect("the PETS camera file (needs ../shared beside the repository)");
        assert!(camera.mapper.pixel_to_ground([385.0, -5000.0]).is_err());
        let out = FrameOutput {
            frame_index: 3,
            t_s: 0.3,
            detections: Vec::new(),
            refined: Vec::new(),
            track_points: vec![point(1, 400.0), point(2, -5000.0), point(3, 500.0)],
            detection_frame: false,
        };
        let mut batch = VideoBatch::default();
        let left_out = add_frame(&mut batch, &out, 1000.0, &camera, 7, "");
        assert_eq!(left_out, 1);
        let ids: Vec<&str> = batch
            .track_points
            .iter()
            .map(|p| p.track_id.as_str())
            .collect();
        assert_eq!(ids, ["1", "3"]);
        let world: Vec<&str> = batch
            .world_points
            .iter()
            .map(|p| p.track_id.as_str())
            .collect();
        assert_eq!(world, ids, "a world point for every logged track point");
        assert_eq!(batch.frames.len(), 1, "the frame itself is logged");
    }
}
