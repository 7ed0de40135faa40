//! One live camera → one run per period (a UTC hour by default), continuously.
//!
//! - **Runs.** A frame belongs to the period its receive time falls in; periods are aligned to
//!   multiples of `run_length_s` since the Unix epoch (3600 s: UTC hours). A run's identity is
//!   the camera, the period's start and the pipeline's parameters (not the URL: a camera
//!   keeps its runs when its address changes). When a frame of the next period arrives, or
//!   the period has been over for a grace time without one, the run is completed and sealed,
//!   so a query always sees the last complete period. A road user present at the turn of a
//!   period is two objects, one per run.
//! - **Gaps.** A lost connection ends the pipeline's segment (its tracks end); the next
//!   frame, after the reconnection, starts a new segment, the pipeline restarted (a new
//!   background model and tracker, the same loaded detector), whose track ids carry the
//!   segment's first frame (`<first frame>.<track>`), so no track bridges the gap. A new
//!   period's run is a new segment too. The gap is logged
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

/// Earlier periods looked at, on start, for a run a stop left incomplete (and, by `watch`,
/// for a period a stop left unfused).
pub(crate) const LOOKBACK_PERIODS: i64 = 48;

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
    let checked = CheckedCamera::new(camera, url, options, stream_options)?;
    // Connect before anything is logged.
    let connected = checked.connect()?;
    let mut store = config.open()?;
    let (mut live, _) = LiveCamera::start(
        &mut store,
        connected,
        options,
        stream_options.runs,
        stream_options.health_file.clone(),
    )?;
    progress.set_total(None);
    let result: Result<()> = (|| {
        while !live.done() {
            let step = live.step(&mut store, Duration::from_millis(200))?;
            if step.status_changed {
                progress.message(live.status());
            }
        }
        Ok(())
    })();
    // Whatever was processed is committed; the run stays incomplete and resumable.
    let ended = live.stop(&mut store);
    progress.finish();
    result?;
    ended
}

/// A live camera's configuration, checked before anything is connected or logged.
pub(crate) struct CheckedCamera {
    camera: CameraFile,
    url: StreamUrl,
    params: PipelineParams,
    stream_params: StreamParams,
    run_length_s: f64,
    model_sha256: Option<String>,
    build: String,
    /// The first segment's pipeline, built before connecting: a model that does not load
    /// fails before a stream is opened, and no frame waits for a detector to load.
    pipeline: Pipeline,
}

impl CheckedCamera {
    /// Checks the camera's names, the URL and the options (errors name the flag or the
    /// URL).
    pub(crate) fn new(
        camera: CameraFile,
        url: &str,
        options: &IngestOptions,
        stream_options: &StreamOptions,
    ) -> Result<CheckedCamera> {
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
        stream_params.validate()?;
        let model_sha256 = options.detector.model_sha256()?;
        let build = build_json(model_sha256.as_deref())?;
        let pipeline = Pipeline::new(options.detector.build(&params)?, params.clone())?;
        Ok(CheckedCamera {
            camera,
            url,
            params,
            stream_params,
            run_length_s,
            model_sha256,
            build,
            pipeline,
        })
    }

    /// Connects and reads the first frame (errors name the URL), and checks the frame size
    /// against the calibration.
    pub(crate) fn connect(self) -> Result<ConnectedCamera> {
        let stream = LiveStream::connect(&self.url, &self.stream_params, &self.camera.id)?;
        check_frame_size(
            &self.url,
            (stream.width_px(), stream.height_px()),
            &self.camera,
        )?;
        Ok(ConnectedCamera {
            checked: self,
            stream,
        })
    }
}

/// A live camera connected (its first frame received), nothing logged yet.
pub(crate) struct ConnectedCamera {
    checked: CheckedCamera,
    stream: LiveStream,
}

impl ConnectedCamera {
    pub(crate) fn camera(&self) -> &CameraFile {
        &self.checked.camera
    }
}

/// A run of an earlier period found when a live camera starts.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct EarlierRun {
    pub period_start_unix_s: f64,
    pub run_id: i64,
}

/// What one [`LiveCamera::step`] did.
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct Step {
    /// The stream delivered something (a frame or a loss).
    pub received: bool,
    /// The start of the period whose run this step completed.
    pub completed_period: Option<f64>,
    /// The status line was renewed.
    pub status_changed: bool,
}

/// One live camera's runs, driven one stream item at a time: by [`ingest_stream`] for one
/// camera, by `watch` for every camera of a site.
pub(crate) struct LiveCamera<'a> {
    live: Live<'a>,
    stream: LiveStream,
    current: Option<OpenRun>,
    /// A loss (or a stop) not yet logged as a gap: since when, and why.
    pending_loss: Option<(f64, String)>,
    completed: u32,
    runs: Option<u32>,
    health: HealthWriter,
}

impl<'a> LiveCamera<'a> {
    /// Logs the calibration and completes a run of an earlier period that a stop left
    /// incomplete (returned, with the newest earlier run found).
    pub(crate) fn start(
        store: &mut Store,
        connected: ConnectedCamera,
        options: &'a IngestOptions,
        runs: Option<u32>,
        health_file: Option<PathBuf>,
    ) -> Result<(LiveCamera<'a>, Option<EarlierRun>)> {
        let ConnectedCamera { checked, stream } = connected;
        let calibration_json = LoggedCalibration::from_camera_file(&checked.camera)?.to_json();
        let (calibration, _) = store.append_calibration(
            &checked.camera.site,
            &checked.camera.id,
            &calibration_json,
        )?;
        let mut live = Live {
            grace_s: checked.stream_params.read_timeout_s + 2.0,
            camera: checked.camera,
            url: checked.url,
            options,
            params: checked.params,
            model_sha256: checked.model_sha256,
            build: checked.build,
            spare: Some(checked.pipeline),
            calibration_id: calibration.calibration_id,
            run_length_s: checked.run_length_s,
            summary_runs: Vec::new(),
            gaps: 0,
            processed: 0,
            dropped_committed: 0,
        };
        // The newest frame an earlier period's run logged: the start of the gap a restart
        // leaves (the current period's own run, when resumed, gives a later one); a run of
        // an earlier period left incomplete is completed.
        let earlier = live.close_stale_runs(store, now_unix_s())?;
        let pending_loss = match earlier {
            Some(run) => store
                .frame_span(run.run_id)?
                .map(|s| (s.last_t_s, NOT_RUNNING.to_string())),
            None => None,
        };
        Ok((
            LiveCamera {
                live,
                stream,
                current: None,
                pending_loss,
                completed: 0,
                runs,
                health: HealthWriter::new(health_file),
            },
            earlier,
        ))
    }

    /// The length of a run, seconds.
    pub(crate) fn run_length_s(&self) -> f64 {
        self.live.run_length_s
    }

    /// This process completed the runs it was asked for.
    pub(crate) fn done(&self) -> bool {
        self.runs.is_some_and(|n| self.completed >= n)
    }

    /// The start of the period whose run is open.
    pub(crate) fn open_period(&self) -> Option<f64> {
        self.current.as_ref().map(|r| r.period_start_unix_s)
    }

    /// The latest status line (connected, fps, lag, drops, run).
    pub(crate) fn status(&self) -> &str {
        &self.health.line
    }

    /// The camera's completed run of the period starting at `period_start_unix_s`.
    pub(crate) fn completed_run_of(
        &self,
        store: &mut Store,
        period_start_unix_s: f64,
    ) -> Result<Option<i64>> {
        let run = self.live.new_run(store, period_start_unix_s)?;
        if !store.has_run_key(&run.run_key())? {
            return Ok(None);
        }
        match store.begin_run(&run, &self.live.build) {
            Ok(RunState::Completed { run_id }) => Ok(Some(run_id)),
            Ok(_) | Err(crosswatch_store::StoreError::BuildChanged { .. }) => Ok(None),
            Err(e) => Err(e.into()),
        }
    }

    /// Takes what the stream delivers within `wait` (nothing once [`Self::done`]).
    pub(crate) fn step(&mut self, store: &mut Store, wait: Duration) -> Result<Step> {
        let mut step = Step::default();
        if self.done() {
            return Ok(step);
        }
        let item = self.stream.recv_timeout(wait)?;
        let now = now_unix_s();
        step.status_changed =
            self.health
                .maybe_write(&self.live, &self.stream, self.current.as_ref(), now)?;
        let run_length_s = self.live.run_length_s;
        let frame = match item {
            None => {
                // No frame: close a period that is over (a stalled stream).
                if let Some(run) = &self.current
                    && now >= run.period_start_unix_s + run_length_s + self.live.grace_s
                {
                    let run = self.current.take().expect("checked");
                    step.completed_period = Some(run.period_start_unix_s);
                    self.live.close(store, run, &self.stream, true)?;
                    self.completed += 1;
                }
                return Ok(step);
            }
            Some(StreamItem::Lost { at_unix_s, reason }) => {
                step.received = true;
                let from = self
                    .current
                    .as_ref()
                    .and_then(|r| r.last_frame_unix_s)
                    .unwrap_or(at_unix_s);
                if let Some(run) = self.current.as_mut() {
                    self.live.end_segment(store, run, &self.stream)?;
                }
                if self.pending_loss.is_none() {
                    self.pending_loss = Some((from, reason));
                }
                return Ok(step);
            }
            Some(StreamItem::Frame(frame)) => frame,
        };
        step.received = true;
        let period = (frame.received_unix_s / run_length_s).floor() * run_length_s;
        if self
            .current
            .as_ref()
            .is_some_and(|r| r.period_start_unix_s != period)
        {
            let run = self.current.take().expect("checked");
            step.completed_period = Some(run.period_start_unix_s);
            self.live.close(store, run, &self.stream, true)?;
            self.completed += 1;
            if self.done() {
                return Ok(step);
            }
        }
        if self.current.is_none() {
            self.current = self.live.open(store, period)?;
            if let Some(t) = self.current.as_ref().and_then(|r| r.last_frame_unix_s) {
                // This period's run resumed: the gap starts at its last frame.
                let reason = self
                    .pending_loss
                    .take()
                    .map_or(NOT_RUNNING.to_string(), |(_, r)| r);
                self.pending_loss = Some((t, reason));
            }
        }
        let Some(run) = self.current.as_mut() else {
            return Ok(step); // a frame of a period already completed (the clock stepped back)
        };
        if let Some((from, reason)) = self.pending_loss.take() {
            self.live.end_segment(store, run, &self.stream)?;
            run.batch.gaps.push(StreamGapEvent {
                from_t_s: from.min(frame.received_unix_s),
                to_t_s: frame.received_unix_s,
                reason,
            });
            self.live.gaps += 1;
        }
        self.live.push(store, run, frame, &self.stream)?;
        Ok(step)
    }

    /// Stops: the open run's processed frames are committed and it stays incomplete and
    /// resumable; the health file is written a last time.
    pub(crate) fn stop(mut self, store: &mut Store) -> Result<StreamSummary> {
        if let Some(run) = self.current.take() {
            self.live.close(store, run, &self.stream, false)?;
        }
        self.health
            .write(&self.live, &self.stream, None, now_unix_s())?;
        Ok(StreamSummary {
            url: self.live.url.redacted().to_string(),
            runs: self.live.summary_runs,
            gaps: self.live.gaps,
            health: self.stream.health(),
        })
    }
}

/// What the runs of a live camera need, kept together.
struct Live<'a> {
    camera: CameraFile,
    url: StreamUrl,
    options: &'a IngestOptions,
    params: PipelineParams,
    model_sha256: Option<String>,
    build: String,
    /// The pipeline the next segment takes: built before connecting, then the previous
    /// segment's, restarted (its detector kept).
    spare: Option<Pipeline>,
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
            pipeline: &self.params,
            model_sha256: self.model_sha256.as_deref(),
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
    /// and seals it when a stop left it incomplete.
    fn close_stale_runs(&mut self, store: &mut Store, now: f64) -> Result<Option<EarlierRun>> {
        let period = (now / self.run_length_s).floor() * self.run_length_s;
        for back in 1..=LOOKBACK_PERIODS {
            let period_start_unix_s = period - back as f64 * self.run_length_s;
            let run = self.new_run(store, period_start_unix_s)?;
            if !store.has_run_key(&run.run_key())? {
                continue;
            }
            let state = match store.begin_run(&run, &self.build) {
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
            return Ok(Some(EarlierRun {
                period_start_unix_s,
                run_id,
            }));
        }
        Ok(None)
    }

    /// Begins (or resumes) the run of a period; `None` when it is already completed.
    fn open(&self, store: &mut Store, period_start_unix_s: f64) -> Result<Option<OpenRun>> {
        let run = self.new_run(store, period_start_unix_s)?;
        let (run_id, next_index, last) = match store.begin_run(&run, &self.build)? {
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
            let pipeline = match self.spare.take() {
                Some(pipeline) => pipeline,
                None => {
                    let detector = self.options.detector.build(&self.params)?;
                    Pipeline::new(detector, self.params.clone())?
                }
            };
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
                &self.camera,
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
        if let Some(mut pipeline) = run.segment.take() {
            let outputs = pipeline.finish()?;
            self.take(store, run, outputs, stream, true)?;
            // The next segment starts afresh with this detector (no network loaded again).
            pipeline.restart()?;
            self.spare = Some(pipeline);
        }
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
        // A run's end frees what its last batches and its seal used; without this the
        // freed memory stays resident and RSS steps up at run ends.
        crosswatch_store::memory::return_freed_memory();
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
    /// The status line of the last report.
    line: String,
}

impl HealthWriter {
    fn new(path: Option<PathBuf>) -> HealthWriter {
        HealthWriter {
            path,
            last: None,
            fps: (0.0, 0.0),
            line: String::new(),
        }
    }

    fn maybe_write(
        &mut self,
        live: &Live<'_>,
        stream: &LiveStream,
        run: Option<&OpenRun>,
        now: f64,
    ) -> Result<bool> {
        let h = stream.health();
        let due = self
            .last
            .is_none_or(|(at, _, _)| at.elapsed() >= Duration::from_secs(1));
        if !due {
            return Ok(false);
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
        self.line = format!(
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
        );
        self.write(live, stream, run, now)?;
        Ok(true)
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
