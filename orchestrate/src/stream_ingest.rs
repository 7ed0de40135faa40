//! One live camera → one run per period (a UTC hour by default), continuously.
//!
//! - **Runs.** A frame belongs to the period its receive time falls in; periods are aligned to
//!   multiples of `run_length_s` since the Unix epoch (3600 s: UTC hours). A run's identity is
//!   the camera, the period's start and the pipeline's parameters (not the URL: a camera
//!   keeps its runs when its address changes). When a frame of the next period arrives, or
//!   the period has been over for a grace time without one, the run is completed and sealed,
//!   so a query always sees the last complete period. A road user present at the turn of a
//!   period is two objects, one per run.
//! - **Gaps.** A lost connection ends the pipeline (its tracks end); the next frame, after the
//!   reconnection, starts a new pipeline whose track ids carry the segment's first frame
//!   (`<first frame>.<track>`), so no track bridges the gap. The gap is logged
//!   (`stream_gaps`: camera, from the last frame before it to the first after it, reason) in
//!   the transaction of the first batch after it: a kill before that batch leaves no gap
//!   row, and the restart logs one gap from the same last frame.
//! - **Crash or kill.** Every committed batch is a checkpoint. On restart the period's run
//!   is resumed: frames continue after its last committed frame, and the time since then is a
//!   gap ("ingest was not running"). Frames that were received but not committed before the
//!   kill are lost (a live stream cannot be replayed); none is logged twice. A run of an
//!   earlier period left incomplete by the stop is completed and sealed.
//! - **Falling behind.** The stream's queue is bounded and drops (see
//!   `crosswatch_ingest::stream`); drops are counted with the batch after them
//!   (`run_checkpoints.frames_dropped`) and in the health file.
//! - **Health.** A JSON file (connected, fps in and out, lag, last frame time, drops,
//!   losses) is rewritten about once a second (a temporary file renamed over it), and the
//!   progress message shows the same as one status line.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use crosswatch_geometry::{CameraFile, LoggedCalibration};
use crosswatch_ingest::pipeline::{FrameOutput, Pipeline, PipelineParams};
use crosswatch_ingest::stream::{
    LiveFrame, LiveStream, StreamHealth, StreamItem, StreamParams, StreamUrl, now_unix_s,
};
use crosswatch_ingest::video::Frame;
use crosswatch_schema::{NewRun, RunKind, SOFTWARE_VERSION, StreamGapEvent, VideoBatch, layout};
use crosswatch_store::{RunOutcome, RunState, Store};
use serde::Serialize;

use crate::camera_ingest::{
    IngestOptions, add_frame, build_json, check_frame_size, check_names, params_json,
    run_begun_under_an_earlier_calibration,
};
use crate::error::{OrchestrateError, Result, invalid};
use crate::progress::Progress;
use crate::store_config::StoreConfig;

/// One hour: a live camera's runs are UTC hours unless told otherwise.
pub const DEFAULT_RUN_LENGTH_S: f64 = 3600.0;

/// Earlier periods looked at, on start, for a run a stop left incomplete.
const LOOKBACK_PERIODS: i64 = 48;

/// The reason of the gap a stopped (or killed) ingest leaves.
const NOT_RUNNING: &str = "ingest was not running";

/// How a live stream is ingested, besides [`IngestOptions`].
#[derive(Debug, Clone)]
pub struct StreamOptions {
    pub stream: StreamParams,
    /// Length of one run, seconds (≥ 1); runs are aligned to its multiples since the Unix
    /// epoch. 3600 in use; tests shorten it.
    pub run_length_s: f64,
    /// Stop after this many runs were completed by this process (`None`: run until
    /// stopped).
    pub runs: Option<u32>,
    /// The health file, rewritten about once a second (`None`: none).
    pub health_file: Option<PathBuf>,
}

impl Default for StreamOptions {
    fn default() -> Self {
        StreamOptions {
            stream: StreamParams::default(),
            run_length_s: DEFAULT_RUN_LENGTH_S,
            runs: None,
            health_file: None,
        }
    }
}

/// The run parameters of a live camera's period: the one place they are written.
#[derive(Debug, Serialize)]
struct LiveRunParams<'a> {
    pipeline: &'a PipelineParams,
    model_sha256: Option<&'a str>,
    calibration_id: i64,
    period_start_unix_s: f64,
    run_length_s: f64,
}

/// One run a live ingest ended.
#[derive(Debug, Clone, Serialize)]
pub struct LiveRunSummary {
    pub run_id: i64,
    pub period_start_unix_s: f64,
    pub frames: u64,
    pub track_points: u64,
    pub frames_dropped: u64,
    /// Completed (and sealed), or left incomplete because the ingest stopped in it.
    pub completed: bool,
}

/// What a live ingest did.
#[derive(Debug, Clone, Serialize)]
pub struct StreamSummary {
    pub url: String,
    pub runs: Vec<LiveRunSummary>,
    /// Gaps logged by this process.
    pub gaps: u64,
    pub health: StreamHealth,
}

/// The health file's content.
#[derive(Debug, Clone, Serialize)]
pub struct HealthReport<'a> {
    pub site: &'a str,
    pub camera: &'a str,
    pub url: &'a str,
    pub connected: bool,
    /// Frames received per second over the last report interval.
    pub fps_in: f64,
    /// Frames processed per second over the last report interval.
    pub fps_out: f64,
    /// Now − receive time of the newest processed frame, seconds.
    pub lag_s: Option<f64>,
    pub last_frame_unix_s: Option<f64>,
    pub frames_received: u64,
    pub frames_processed: u64,
    pub frames_dropped: u64,
    pub losses: u64,
    pub reconnects: u64,
    pub run_id: Option<i64>,
    pub updated_unix_s: f64,
}

/// The run of the period being ingested.
struct OpenRun {
    run_id: i64,
    period_start_unix_s: f64,
    next_index: u64,
    /// Receive time of its newest logged frame.
    last_frame_unix_s: Option<f64>,
    /// The pipeline of the current segment; `None` between segments (after a loss).
    segment: Option<Pipeline>,
    /// The current segment's track-id prefix (its first frame index and a dot).
    track_prefix: String,
    batch: VideoBatch,
    frames: u64,
    track_points: u64,
    dropped: u64,
}

/// Ingests the live stream `url` of the camera of `camera_file` until `stream.runs` runs
/// are completed (or forever). A bad URL, an unreachable server or a stream that delivers no
/// frame within the timeouts fails before anything is logged.
pub fn ingest_stream(
    config: &StoreConfig,
    url: &str,
    camera_file: &Path,
    options: &IngestOptions,
    stream_options: &StreamOptions,
    progress: &dyn Progress,
) -> Result<StreamSummary> {
    let camera = CameraFile::load(camera_file)?;
    check_names(&camera)?;
    let run_length_s = stream_options.run_length_s;
    if !(run_length_s.is_finite() && run_length_s >= 1.0) {
        return invalid(format!(
            "run length {run_length_s} s must be at least 1 second"
        ));
    }
    if options.max_frames.is_some() {
        return invalid("--max-frames is for files; a live stream stops after --runs runs");
    }
    if options.batch_frames == 0 {
        return invalid("--batch-frames must be at least 1");
    }
    let url = StreamUrl::parse(url)?;
    let params = options.pipeline_params(camera.fps_override)?;
    let stream_params = StreamParams {
        target_fps: options.fps,
        ..stream_options.stream.clone()
    };
    let model_sha256 = options.detector.model_sha256()?;
    let build = build_json(model_sha256.as_deref())?;
    let calibration_json = LoggedCalibration::from_camera_file(&camera)?.to_json();

    // Connect before anything is logged.
    let stream = LiveStream::connect(&url, &stream_params, &camera.id)?;
    check_frame_size(&url, (stream.width_px(), stream.height_px()), &camera)?;
    let mut store = config.open()?;
    let (calibration, _) = store.append_calibration(&camera.site, &camera.id, &calibration_json)?;
    let mut live = Live {
        camera: &camera,
        url: &url,
        options,
        params: &params,
        model_sha256: model_sha256.as_deref(),
        build: &build,
        calibration_id: calibration.calibration_id,
        run_length_s,
        grace_s: stream_params.read_timeout_s + 2.0,
        summary_runs: Vec::new(),
        gaps: 0,
        processed: 0,
        dropped_committed: 0,
    };
    // The newest frame an earlier period's run logged: the start of the gap a restart
    // leaves (the current period's own run, when resumed, gives a later one); a run of an
    // earlier period left incomplete is completed.
    let mut pending_loss: Option<(f64, String)> = live
        .close_stale_runs(&mut store, now_unix_s())?
        .map(|t| (t, NOT_RUNNING.to_string()));

    let mut current: Option<OpenRun> = None;
    let mut completed = 0u32;
    let mut health = HealthWriter::new(stream_options.health_file.clone());
    progress.set_total(None);
    let result: Result<()> = (|| {
        loop {
            if stream_options.runs.is_some_and(|n| completed >= n) {
                return Ok(());
            }
            let item = stream.recv_timeout(Duration::from_millis(200))?;
            let now = now_unix_s();
            health.maybe_write(&live, &stream, current.as_ref(), now, progress)?;
            let frame = match item {
                None => {
                    // No frame: close a period that is over (a stalled stream).
                    if let Some(run) = &current
                        && now >= run.period_start_unix_s + run_length_s + live.grace_s
                    {
                        let run = current.take().expect("checked");
                        live.close(&mut store, run, &stream, true)?;
                        completed += 1;
                    }
                    continue;
                }
                Some(StreamItem::Lost { at_unix_s, reason }) => {
                    let from = current
                        .as_ref()
                        .and_then(|r| r.last_frame_unix_s)
                        .unwrap_or(at_unix_s);
                    if let Some(run) = current.as_mut() {
                        live.end_segment(&mut store, run, &stream)?;
                    }
                    if pending_loss.is_none() {
                        pending_loss = Some((from, reason));
                    }
                    continue;
                }
                Some(StreamItem::Frame(frame)) => frame,
            };
            let period = (frame.received_unix_s / run_length_s).floor() * run_length_s;
            if current
                .as_ref()
                .is_some_and(|r| r.period_start_unix_s != period)
            {
                let run = current.take().expect("checked");
                live.close(&mut store, run, &stream, true)?;
                completed += 1;
                if stream_options.runs.is_some_and(|n| completed >= n) {
                    return Ok(());
                }
            }
            if current.is_none() {
                current = live.open(&mut store, period)?;
                if let Some(t) = current.as_ref().and_then(|r| r.last_frame_unix_s) {
                    // This period's run resumed: the gap starts at its last frame.
                    let reason = pending_loss
                        .take()
                        .map_or(NOT_RUNNING.to_string(), |(_, r)| r);
                    pending_loss = Some((t, reason));
                }
            }
            let Some(run) = current.as_mut() else {
                continue; // a frame of a period already completed (the clock stepped back)
            };
            if let Some((from, reason)) = pending_loss.take() {
                live.end_segment(&mut store, run, &stream)?;
                run.batch.gaps.push(StreamGapEvent {
                    from_t_s: from.min(frame.received_unix_s),
                    to_t_s: frame.received_unix_s,
                    reason,
                });
                live.gaps += 1;
            }
            live.push(&mut store, run, frame, &stream)?;
        }
    })();
    // Whatever was processed is committed; the run stays incomplete and resumable.
    let ended = match current.take() {
        Some(run) => live.close(&mut store, run, &stream, false).map(|_| ()),
        None => Ok(()),
    };
    progress.finish();
    result?;
    ended?;
    health.write(&live, &stream, None, now_unix_s())?;
    Ok(StreamSummary {
        url: url.redacted().to_string(),
        runs: live.summary_runs,
        gaps: live.gaps,
        health: stream.health(),
    })
}

/// What the loop of [`ingest_stream`] needs of a camera, kept together.
struct Live<'a> {
    camera: &'a CameraFile,
    url: &'a StreamUrl,
    options: &'a IngestOptions,
    params: &'a PipelineParams,
    model_sha256: Option<&'a str>,
    build: &'a str,
    calibration_id: i64,
    run_length_s: f64,
    /// How long after a period's end a run waits for a late frame before it is closed.
    grace_s: f64,
    summary_runs: Vec<LiveRunSummary>,
    /// Gaps this process found.
    gaps: u64,
    /// Frames this process pushed into a pipeline.
    processed: u64,
    /// The stream's drop count at the last committed batch (drops are counted with the
    /// batch after them).
    dropped_committed: u64,
}

impl Live<'_> {
    /// The run of the period starting at `period_start_unix_s` (resolved to one begun
    /// under an earlier calibration, as file runs are).
    fn new_run(&self, store: &Store, period_start_unix_s: f64) -> Result<NewRun> {
        use sha2::{Digest, Sha256};
        let run_params = |calibration_id| LiveRunParams {
            pipeline: self.params,
            model_sha256: self.model_sha256,
            calibration_id,
            period_start_unix_s,
            run_length_s: self.run_length_s,
        };
        let identity = format!(
            "live camera {}/{} from {period_start_unix_s}",
            self.camera.site, self.camera.id
        );
        let run = NewRun {
            kind: RunKind::IngestVideo,
            site: self.camera.site.clone(),
            camera: Some(self.camera.id.clone()),
            source_path: self.url.redacted().to_string(),
            content_sha256: hex::encode(Sha256::digest(identity.as_bytes())),
            params_json: params_json(&run_params(self.calibration_id))?,
            software_version: SOFTWARE_VERSION.to_owned(),
        };
        run_begun_under_an_earlier_calibration(
            store,
            &self.camera.site,
            &self.camera.id,
            self.calibration_id,
            run,
            |id| params_json(&run_params(id)),
        )
    }

    /// Finds the newest run of an earlier period (within [`LOOKBACK_PERIODS`]); completes
    /// and seals it when a stop left it incomplete. Returns the time of its last frame.
    fn close_stale_runs(&mut self, store: &mut Store, now: f64) -> Result<Option<f64>> {
        let period = (now / self.run_length_s).floor() * self.run_length_s;
        for back in 1..=LOOKBACK_PERIODS {
            let run = self.new_run(store, period - back as f64 * self.run_length_s)?;
            if !store.has_run_key(&run.run_key())? {
                continue;
            }
            let state = match store.begin_run(&run, self.build) {
                Ok(state) => state,
                // Begun by another build (crosswatch was upgraded while it was stopped): it
                // stays as that build left it, and this one starts afresh.
                Err(crosswatch_store::StoreError::BuildChanged { .. }) => return Ok(None),
                Err(e) => return Err(e.into()),
            };
            let (RunState::Completed { run_id }
            | RunState::New { run_id }
            | RunState::Incomplete { run_id, .. }) = state;
            let span = store.frame_span(run_id)?;
            if matches!(state, RunState::Incomplete { .. }) {
                store.finish_run(
                    run_id,
                    RunOutcome::Completed,
                    &format!(
                        "{} frames; the period ended while the ingest was not running",
                        span.map_or(0, |s| s.frames)
                    ),
                )?;
                store.seal()?;
            }
            return Ok(span.map(|s| s.last_t_s));
        }
        Ok(None)
    }

    /// Begins (or resumes) the run of a period; `None` when it is already completed.
    fn open(&self, store: &mut Store, period_start_unix_s: f64) -> Result<Option<OpenRun>> {
        let run = self.new_run(store, period_start_unix_s)?;
        let (run_id, next_index, last) = match store.begin_run(&run, self.build)? {
            RunState::Completed { .. } => return Ok(None),
            RunState::New { run_id } => (run_id, 0, None),
            RunState::Incomplete { run_id, .. } => match store.frame_span(run_id)? {
                Some(span) => (run_id, span.last_index + 1, Some(span.last_t_s)),
                None => (run_id, 0, None),
            },
        };
        Ok(Some(OpenRun {
            run_id,
            period_start_unix_s,
            next_index,
            last_frame_unix_s: last,
            segment: None,
            track_prefix: String::new(),
            batch: VideoBatch::default(),
            frames: 0,
            track_points: 0,
            dropped: 0,
        }))
    }

    /// Processes one frame into the run's current segment (a new one if none).
    fn push(
        &mut self,
        store: &mut Store,
        run: &mut OpenRun,
        frame: LiveFrame,
        stream: &LiveStream,
    ) -> Result<()> {
        if run.segment.is_none() {
            let detector = self.options.detector.build(self.params)?;
            let pipeline = Pipeline::new(detector, self.params.clone())?;
            run.segment = Some(pipeline);
            run.track_prefix = format!("{}.", run.next_index);
        }
        let index = run.next_index;
        run.next_index += 1;
        run.last_frame_unix_s = Some(frame.received_unix_s);
        self.processed += 1;
        let pipeline = run.segment.as_mut().expect("made above");
        let outputs = pipeline.push(Frame {
            index,
            t_s: frame.received_unix_s - run.period_start_unix_s,
            image: frame.image,
        })?;
        self.take(store, run, outputs, stream, false)
    }

    /// Turns outputs into events; commits when the batch is full (or `flush`).
    fn take(
        &mut self,
        store: &mut Store,
        run: &mut OpenRun,
        outputs: Vec<FrameOutput>,
        stream: &LiveStream,
        flush: bool,
    ) -> Result<()> {
        for out in outputs {
            add_frame(
                &mut run.batch,
                &out,
                run.period_start_unix_s,
                self.camera,
                self.calibration_id,
                &run.track_prefix,
            );
        }
        if run.batch.frames.len() >= self.options.batch_frames
            || (flush && !run.batch.frames.is_empty())
        {
            let dropped_total = stream.health().frames_dropped;
            let mut batch = std::mem::take(&mut run.batch);
            batch.frames_dropped = dropped_total.saturating_sub(self.dropped_committed);
            let counts = store.append_video_batch(run.run_id, &batch)?;
            run.frames += counts.frames;
            run.track_points += counts.track_points;
            run.dropped += batch.frames_dropped;
            self.dropped_committed = dropped_total;
        }
        Ok(())
    }

    /// Ends the current segment: the pipeline's last frames into the log.
    fn end_segment(
        &mut self,
        store: &mut Store,
        run: &mut OpenRun,
        stream: &LiveStream,
    ) -> Result<()> {
        if let Some(pipeline) = run.segment.as_mut() {
            let outputs = pipeline.finish()?;
            self.take(store, run, outputs, stream, true)?;
        }
        run.segment = None;
        Ok(())
    }

    /// Ends a run: its last frames committed; when `complete`, completed and sealed,
    /// otherwise left resumable (sealed as far as it got).
    fn close(
        &mut self,
        store: &mut Store,
        mut run: OpenRun,
        stream: &LiveStream,
        complete: bool,
    ) -> Result<()> {
        self.end_segment(store, &mut run, stream)?;
        if complete {
            let span = store.frame_span(run.run_id)?;
            store.finish_run(
                run.run_id,
                RunOutcome::Completed,
                &format!(
                    "{} frames, {} dropped, from {}",
                    span.map_or(0, |s| s.frames),
                    span.map_or(0, |s| s.frames_dropped),
                    self.url
                ),
            )?;
        }
        store.seal()?;
        self.summary_runs.push(LiveRunSummary {
            run_id: run.run_id,
            period_start_unix_s: run.period_start_unix_s,
            frames: run.frames,
            track_points: run.track_points,
            frames_dropped: run.dropped,
            completed: complete,
        });
        Ok(())
    }
}

/// Writes the health file and the status line about once a second.
struct HealthWriter {
    path: Option<PathBuf>,
    last: Option<(Instant, u64, u64)>,
    fps: (f64, f64),
}

impl HealthWriter {
    fn new(path: Option<PathBuf>) -> HealthWriter {
        HealthWriter {
            path,
            last: None,
            fps: (0.0, 0.0),
        }
    }

    fn maybe_write(
        &mut self,
        live: &Live<'_>,
        stream: &LiveStream,
        run: Option<&OpenRun>,
        now: f64,
        progress: &dyn Progress,
    ) -> Result<()> {
        let h = stream.health();
        let due = self
            .last
            .is_none_or(|(at, _, _)| at.elapsed() >= Duration::from_secs(1));
        if !due {
            return Ok(());
        }
        if let Some((at, received, processed)) = self.last {
            let dt = at.elapsed().as_secs_f64().max(1e-9);
            self.fps = (
                (h.frames_received - received) as f64 / dt,
                (live.processed - processed) as f64 / dt,
            );
        }
        self.last = Some((Instant::now(), h.frames_received, live.processed));
        let lag = run.and_then(|r| r.last_frame_unix_s).map(|t| now - t);
        progress.message(&format!(
            "{} {}: {:.1} fps in, {:.1} out, lag {}, {} dropped, {} reconnects{}",
            live.camera.id,
            if h.connected {
                "connected"
            } else {
                "reconnecting"
            },
            self.fps.0,
            self.fps.1,
            lag.map_or_else(|| "-".to_string(), |l| format!("{l:.1} s")),
            h.frames_dropped,
            h.reconnects,
            run.map_or_else(String::new, |r| format!(
                ", run {} from {}",
                r.run_id,
                layout::utc_rfc3339(r.period_start_unix_s)
            )),
        ));
        self.write(live, stream, run, now)
    }

    fn write(
        &self,
        live: &Live<'_>,
        stream: &LiveStream,
        run: Option<&OpenRun>,
        now: f64,
    ) -> Result<()> {
        let Some(path) = &self.path else {
            return Ok(());
        };
        let h = stream.health();
        let report = HealthReport {
            site: &live.camera.site,
            camera: &live.camera.id,
            url: live.url.redacted(),
            connected: h.connected,
            fps_in: self.fps.0,
            fps_out: self.fps.1,
            lag_s: run.and_then(|r| r.last_frame_unix_s).map(|t| now - t),
            last_frame_unix_s: h.last_frame_unix_s,
            frames_received: h.frames_received,
            frames_processed: live.processed,
            frames_dropped: h.frames_dropped,
            losses: h.losses,
            reconnects: h.reconnects,
            run_id: run.map(|r| r.run_id),
            updated_unix_s: now,
        };
        let io = |what| {
            move |source| OrchestrateError::Io {
                path: path.clone(),
                what,
                source,
            }
        };
        let json = serde_json::to_vec_pretty(&report)
            .map_err(|e| OrchestrateError::Internal(format!("health report: {e}")))?;
        let tmp = path.with_extension("json.tmp");
        std::fs::write(&tmp, json).map_err(io("cannot write the health file"))?;
        std::fs::rename(&tmp, path).map_err(io("cannot replace the health file"))
    }
}
