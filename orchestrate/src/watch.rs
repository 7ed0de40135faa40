//! Every live camera of a site, continuously: per-camera runs per period, and one fused run
//! per period.
//!
//! - **Cameras.** Each camera of the site file has a `stream` URL. Each is a
//!   [`LiveCamera`], exactly as `ingest URL --camera F` runs it: the same run per period (a
//!   UTC hour), the same gaps, resume after a kill, reconnection and health file
//!   (`<health dir>/<camera>.json`). Every camera must deliver a first frame before
//!   anything is logged for it, and all must connect at the start (a wrong URL is a
//!   configuration error, named at once). They connect at the same time, and each starts
//!   as soon as it has its first frame: OpenCV's FFmpeg backend opens one stream at a time
//!   (a process-wide lock), and a camera waiting for the others would fill its queue. A
//!   camera that does not connect ends the watch; the others keep what they logged
//!   meanwhile. After the start a lost camera is reconnected for as long as the watch
//!   runs, and the others go on.
//! - **Threads.** The main thread takes, in turn, what each camera's stream thread has
//!   received, runs that camera's pipeline and logs its batches. Fusion runs on a thread of
//!   its own with its own connection to the store, so that an hour's fusion never holds up
//!   the cameras (their queues would fill and drop frames meanwhile).
//! - **Fusion per period, from the log.** When no camera has a period's run open any more
//!   (every one of them completed it, or has none), the period's completed camera runs are
//!   fused into one fused run (kind `ingest_video`, camera NULL), the same as a site ingest
//!   of recorded video logs, with one difference: it is computed from the logged track
//!   boxes, not from the pictures, so the epipolar search has no template (NCC) step. The
//!   fused run is therefore a function of what the log holds: a kill anywhere, then a
//!   restart, gives the fused run that an uninterrupted watch would have given for the same
//!   logged frames, and a fused run is never half written (it is one transaction).
//! - **Alignment.** A frame's site time is its receive time + the camera's `time_offset_s`;
//!   frames are grouped as a site ingest groups them (the earliest pending frame and every
//!   camera's frame within half a frame interval). A pause in which no camera logged a frame
//!   for longer than [`PAUSE_FRAMES`] frame intervals (everything was down, or the watch was
//!   not running) ends every fused track: no fused track bridges it.
//! - **Cameras missing from a period** (never connected in it) are not inputs of its fused
//!   run; the reference camera, when missing, is replaced by the first camera present.
//! - **After a stop**, every earlier period (up to 48 back) with completed camera runs of
//!   the site that no fused run has as inputs is fused at the start: a kill during a
//!   fusion, or a stop right after an hour's end, loses no fused run.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::mpsc::{Receiver, RecvTimeoutError, SyncSender, TryRecvError, sync_channel};
use std::time::Duration;

use crosswatch_fusion::{
    FusedTrackPoint, FusionCamera, FusionParams, GroundTracker, Observation, TrackerParams,
    fuse_frame,
};
use crosswatch_geometry::{CameraSource, SiteCameras};
use crosswatch_ingest::stream::StreamParams;
use crosswatch_schema::{RoadUserClass, layout};
use crosswatch_store::{AppendOutcome, LoggedTrackPoint, Store};
use serde::Serialize;

use crate::camera_ingest::{IngestOptions, error_chain};
use crate::error::{Context, OrchestrateError, Result, invalid};
use crate::progress::Progress;
use crate::site_ingest::{FusedInputRun, FusedRunOutcome, FusedRunSource, log_fused_run};
use crate::store_config::StoreConfig;
use crate::stream_ingest::{
    CheckedCamera, DEFAULT_RUN_LENGTH_S, LOOKBACK_PERIODS, LiveCamera, StreamOptions, StreamSummary,
};

/// A pause longer than this many frame intervals in which no camera logged a frame ends
/// every fused track.
pub const PAUSE_FRAMES: f64 = 5.0;

/// How a site is watched, besides [`IngestOptions`].
#[derive(Debug, Clone)]
pub struct WatchOptions {
    pub stream: StreamParams,
    /// Length of one run, seconds (3600: UTC hours; tests shorten it).
    pub run_length_s: f64,
    /// Stop after every camera completed this many runs (`None`: run until stopped).
    pub runs: Option<u32>,
    /// A folder for one health file per camera (`<camera>.json`), rewritten about once a
    /// second.
    pub health_dir: Option<PathBuf>,
}

impl Default for WatchOptions {
    fn default() -> Self {
        WatchOptions {
            stream: StreamParams::default(),
            run_length_s: DEFAULT_RUN_LENGTH_S,
            runs: None,
            health_dir: None,
        }
    }
}

/// One period's fused run.
#[derive(Debug, Clone, Serialize)]
pub struct FusedPeriod {
    pub period_start_unix_s: f64,
    pub fused_run_id: i64,
    /// false: the fused run was already in the log (nothing added).
    pub added: bool,
    /// The cameras whose runs it fused.
    pub cameras: Vec<String>,
    pub fused_world_points: u64,
    pub merged_tracks: usize,
    pub dropped_tracks: usize,
}

/// What a watch did.
#[derive(Debug, Clone, Serialize)]
pub struct WatchSummary {
    pub site: String,
    /// Each camera's runs, gaps and stream counters.
    pub cameras: Vec<StreamSummary>,
    pub fused: Vec<FusedPeriod>,
}

/// Watches every camera of the site file `site_path` until each completed `watch.runs`
/// runs (or forever), fusing each period when its camera runs are complete.
pub fn watch_site(
    config: &StoreConfig,
    site_path: &Path,
    options: &IngestOptions,
    watch: &WatchOptions,
    progress: &dyn Progress,
) -> Result<WatchSummary> {
    let site = SiteCameras::load(site_path)?;
    layout::validate_site_name(&site.site)
        .with_context(|| format!("{}: site", site_path.display()))?;
    let stream_options = StreamOptions {
        stream: watch.stream.clone(),
        run_length_s: watch.run_length_s,
        runs: watch.runs,
        health_file: None,
    };
    let mut checked = Vec::new();
    for cam in &site.cameras {
        let CameraSource::Stream(url) = &cam.source else {
            return invalid(format!(
                "{}: camera {:?} has a recorded video, not a stream; `crosswatch ingest --site {}` ingests recorded videos",
                site_path.display(),
                cam.id,
                site_path.display()
            ));
        };
        checked.push(
            CheckedCamera::new(cam.camera.clone(), url, options, &stream_options)
                .with_context(|| format!("{}: camera {:?}", site_path.display(), cam.id))?,
        );
    }
    if let Some(dir) = &watch.health_dir {
        std::fs::create_dir_all(dir).map_err(|source| OrchestrateError::Io {
            path: dir.clone(),
            what: "cannot create the health folder",
            source,
        })?;
    }
    let mut store = config.open()?;
    let (mut cameras, started_periods) = start_cameras(
        &mut store, &site, site_path, checked, options, watch, progress,
    )?;
    let motion_only = options.detector.model_sha256()?.is_none();
    let fusion = FusionThread::start(config, &site, site_path, motion_only)?;

    // Earlier periods a stop left unfused.
    let now_period = {
        let length = cameras[0].run_length_s();
        (crosswatch_ingest::stream::now_unix_s() / length).floor() * length
    };
    for back in (1..=LOOKBACK_PERIODS).rev() {
        let p = now_period - back as f64 * cameras[0].run_length_s();
        let runs = completed_runs_of(&mut store, &cameras, p)?;
        let mut unfused = false;
        for &(_, run_id) in &runs {
            unfused |= !store.is_fusion_input(run_id)?;
        }
        if unfused {
            fusion.send(p, runs)?;
        }
    }

    progress.set_total(None);
    let mut fused = Vec::new();
    // Periods waiting for their fused run, in the order their runs were completed.
    let mut to_fuse: Vec<f64> = started_periods;
    let result: Result<()> = (|| {
        loop {
            let mut received = false;
            let mut status_changed = false;
            for cam in &mut cameras {
                let step = cam.step(&mut store, Duration::ZERO)?;
                received |= step.received;
                status_changed |= step.status_changed;
                if let Some(p) = step.completed_period
                    && !to_fuse.contains(&p)
                {
                    to_fuse.push(p);
                }
            }
            // A period is fused when no camera still has it, or an earlier one, open.
            let ready: Vec<f64> = to_fuse
                .iter()
                .copied()
                .filter(|&p| {
                    cameras
                        .iter()
                        .all(|c| c.open_period().is_none_or(|q| q > p))
                })
                .collect();
            for p in ready {
                to_fuse.retain(|&q| q != p);
                let runs = completed_runs_of(&mut store, &cameras, p)?;
                fusion.send(p, runs)?;
            }
            while let Some(period) = fusion.try_recv()? {
                progress.advance(1);
                fused.push(period);
            }
            if status_changed {
                let line: Vec<&str> = cameras.iter().map(|c| c.status()).collect();
                progress.message(&line.join(" | "));
            }
            if watch.runs.is_some() && to_fuse.is_empty() && cameras.iter().all(|c| c.done()) {
                return Ok(());
            }
            if !received {
                std::thread::sleep(Duration::from_millis(10));
            }
        }
    })();
    // Whatever was processed is committed; open runs stay incomplete and resumable.
    let mut summaries = Vec::new();
    let mut stopped: Result<()> = Ok(());
    for cam in cameras {
        match cam.stop(&mut store) {
            Ok(s) => summaries.push(s),
            Err(e) => stopped = stopped.and(Err(e)),
        }
    }
    // The periods sent are fused before the watch ends.
    let finished = fusion.finish();
    progress.finish();
    result?;
    stopped?;
    fused.extend(finished?);
    Ok(WatchSummary {
        site: site.site.clone(),
        cameras: summaries,
        fused,
    })
}

/// Connects every camera at once and starts each as soon as it delivered its first frame,
/// taking its frames while the others connect: OpenCV's FFmpeg backend opens one stream at
/// a time (a process-wide lock), so a camera that waited for all the others would fill its
/// queue and drop frames. A camera that does not connect ends the watch with its error
/// (with every camera's, in the site file's order, when several fail); the cameras started
/// before that keep what they logged, their runs resumable. Returns the cameras in the site
/// file's order and the periods whose runs were completed meanwhile.
fn start_cameras<'a>(
    store: &mut Store,
    site: &SiteCameras,
    site_path: &Path,
    checked: Vec<CheckedCamera>,
    options: &'a IngestOptions,
    watch: &WatchOptions,
    progress: &dyn Progress,
) -> Result<(Vec<LiveCamera<'a>>, Vec<f64>)> {
    let n = checked.len();
    let mut started: Vec<Option<LiveCamera<'a>>> = (0..n).map(|_| None).collect();
    let mut completed_periods = Vec::new();
    let mut failures: Vec<(usize, OrchestrateError)> = Vec::new();
    progress.message(&format!("connecting to {n} cameras"));
    let outcome = std::thread::scope(|scope| -> Result<()> {
        let (sender, connected) = std::sync::mpsc::channel();
        for (i, (cam, c)) in site.cameras.iter().zip(checked).enumerate() {
            let sender = sender.clone();
            scope.spawn(move || {
                let result = c
                    .connect()
                    .with_context(|| format!("{}: camera {:?}", site_path.display(), cam.id));
                let _ = sender.send((i, result));
            });
        }
        drop(sender);
        let mut waiting = n;
        while waiting > 0 {
            match connected.recv_timeout(Duration::from_millis(10)) {
                Ok((i, Ok(c))) => {
                    waiting -= 1;
                    if failures.is_empty() {
                        let health_file = watch
                            .health_dir
                            .as_ref()
                            .map(|dir| dir.join(format!("{}.json", c.camera().id)));
                        let (live, _) =
                            LiveCamera::start(store, c, options, watch.runs, health_file)?;
                        started[i] = Some(live);
                        progress.message(&format!("{} of {n} cameras connected", n - waiting));
                    }
                }
                Ok((i, Err(e))) => {
                    waiting -= 1;
                    failures.push((i, e));
                }
                Err(RecvTimeoutError::Timeout) => {}
                Err(RecvTimeoutError::Disconnected) => {
                    return Err(OrchestrateError::Internal(
                        "a camera's connecting thread ended without a result".to_string(),
                    ));
                }
            }
            for cam in started.iter_mut().flatten() {
                if let Some(p) = cam.step(store, Duration::ZERO)?.completed_period
                    && !completed_periods.contains(&p)
                {
                    completed_periods.push(p);
                }
            }
        }
        Ok(())
    });
    failures.sort_by_key(|(i, _)| *i);
    let failed = match outcome {
        Err(e) => Some(e),
        Ok(()) if failures.len() > 1 => Some(OrchestrateError::Invalid(format!(
            "{} cameras did not connect:\n{}",
            failures.len(),
            failures
                .iter()
                .map(|(_, e)| format!("  {}", error_chain(e)))
                .collect::<Vec<_>>()
                .join("\n")
        ))),
        Ok(()) => failures.pop().map(|(_, e)| e),
    };
    if let Some(e) = failed {
        // What the started cameras processed is committed; their runs stay resumable.
        for cam in started.into_iter().flatten() {
            let _ = cam.stop(store);
        }
        return Err(e);
    }
    let cameras = started
        .into_iter()
        .collect::<Option<Vec<_>>>()
        .ok_or_else(|| {
            OrchestrateError::Internal("a camera connected without starting".to_string())
        })?;
    Ok((cameras, completed_periods))
}

/// Each camera's completed run of a period: (camera index, run id).
fn completed_runs_of(
    store: &mut Store,
    cameras: &[LiveCamera<'_>],
    period_start_unix_s: f64,
) -> Result<Vec<(usize, i64)>> {
    let mut runs = Vec::new();
    for (i, cam) in cameras.iter().enumerate() {
        if let Some(run_id) = cam.completed_run_of(store, period_start_unix_s)? {
            runs.push((i, run_id));
        }
    }
    Ok(runs)
}

/// Periods to fuse, in: (period start, its camera runs); fused periods, out.
type FusionJob = (f64, Vec<(usize, i64)>);

/// The thread that fuses periods, with its own connection to the store.
struct FusionThread {
    jobs: Option<SyncSender<FusionJob>>,
    done: Receiver<Result<FusedPeriod>>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl FusionThread {
    fn start(
        config: &StoreConfig,
        site: &SiteCameras,
        site_path: &Path,
        motion_only: bool,
    ) -> Result<FusionThread> {
        let mut store = config.open()?;
        let site = site.clone();
        let site_path = site_path.to_path_buf();
        // One job per period: a few at most wait (the bound is never reached in use).
        let (jobs, incoming) = sync_channel::<FusionJob>(2 * LOOKBACK_PERIODS as usize);
        let (results, done) = sync_channel::<Result<FusedPeriod>>(2 * LOOKBACK_PERIODS as usize);
        let thread = std::thread::Builder::new()
            .name("fusion".into())
            .spawn(move || {
                for (period, runs) in incoming {
                    let fused =
                        fuse_period(&mut store, &site, &site_path, &runs, period, motion_only);
                    // A fused period's reads, fusion and seal free their memory here.
                    crosswatch_store::memory::return_freed_memory();
                    if results.send(fused).is_err() {
                        return;
                    }
                }
            })
            .map_err(|e| OrchestrateError::Internal(format!("starting the fusion thread: {e}")))?;
        Ok(FusionThread {
            jobs: Some(jobs),
            done,
            thread: Some(thread),
        })
    }

    fn send(&self, period_start_unix_s: f64, runs: Vec<(usize, i64)>) -> Result<()> {
        if runs.is_empty() {
            return Ok(());
        }
        let ended = || OrchestrateError::Internal("the fusion thread ended".into());
        self.jobs
            .as_ref()
            .ok_or_else(ended)?
            .send((period_start_unix_s, runs))
            .map_err(|_| ended())
    }

    /// A fused period, when one is done.
    fn try_recv(&self) -> Result<Option<FusedPeriod>> {
        match self.done.try_recv() {
            Ok(fused) => fused.map(Some),
            Err(TryRecvError::Empty) => Ok(None),
            Err(TryRecvError::Disconnected) => Err(OrchestrateError::Internal(
                "the fusion thread stopped (a bug in crosswatch)".into(),
            )),
        }
    }

    /// Waits for the periods sent so far; returns those not yet received.
    fn finish(mut self) -> Result<Vec<FusedPeriod>> {
        self.jobs = None;
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
        self.done.try_iter().collect()
    }
}

/// Fuses the camera runs (`runs`: site camera index, run id) of the period starting at
/// `period_start_unix_s`, and seals.
fn fuse_period(
    store: &mut Store,
    site: &SiteCameras,
    site_path: &Path,
    runs: &[(usize, i64)],
    period_start_unix_s: f64,
    motion_only: bool,
) -> Result<FusedPeriod> {
    let outcome = fuse_logged_runs(
        store,
        site,
        site_path,
        runs,
        period_start_unix_s,
        motion_only,
    )
    .with_context(|| {
        format!(
            "fusing the period from {}",
            layout::utc_rfc3339(period_start_unix_s)
        )
    })?;
    store.seal()?;
    let (fused_run_id, added) = match outcome.run {
        AppendOutcome::Added { run_id, .. } => (run_id, true),
        AppendOutcome::AlreadyPresent { run_id } => (run_id, false),
    };
    Ok(FusedPeriod {
        period_start_unix_s,
        fused_run_id,
        added,
        cameras: runs
            .iter()
            .map(|&(i, _)| site.cameras[i].id.clone())
            .collect(),
        fused_world_points: store.run_digest(fused_run_id)?.world_points,
        merged_tracks: outcome.finished.merged_tracks,
        dropped_tracks: outcome.finished.dropped_tracks,
    })
}

/// Frames of a camera run whose track points [`LoggedFrames`] reads at a time: a minute at
/// 25 fps, so a fused hour holds a few thousand track points per camera, not the hour's.
const FRAMES_PER_READ: usize = 1500;

/// One camera run's logged frames, read in order, each with its track boxes, for fusing
/// from the log: every frame's time is read at once, the track points a chunk of
/// [`FRAMES_PER_READ`] frames at a time.
struct LoggedFrames {
    run_id: i64,
    /// (frame index, site time − the period's start), in frame order.
    frames: Vec<(u64, f64)>,
    /// The next frame's position in `frames`.
    next: usize,
    /// The track points of `frames[next..chunk_end]`, by frame, the next frame's first.
    points: std::collections::VecDeque<LoggedTrackPoint>,
    chunk_end: usize,
    frames_per_read: usize,
}

impl LoggedFrames {
    fn load(
        store: &Store,
        run_id: i64,
        offset_s: f64,
        frames_per_read: usize,
    ) -> Result<LoggedFrames> {
        let frames = store
            .frame_times_of_run(run_id)?
            .into_iter()
            .map(|(index, t_s)| (index, t_s + offset_s))
            .collect();
        Ok(LoggedFrames {
            run_id,
            frames,
            next: 0,
            points: std::collections::VecDeque::new(),
            chunk_end: 0,
            frames_per_read: frames_per_read.max(1),
        })
    }

    /// The next frame's track points; `None` after the last frame.
    fn take_next(&mut self, store: &Store) -> Result<Option<Vec<LoggedTrackPoint>>> {
        let Some(&(index, _)) = self.frames.get(self.next) else {
            return Ok(None);
        };
        if self.next >= self.chunk_end {
            self.chunk_end = (self.next + self.frames_per_read).min(self.frames.len());
            let last = self.frames[self.chunk_end - 1].0;
            self.points = store
                .track_points_of_frames(self.run_id, index, last)?
                .into();
        }
        self.next += 1;
        let mut of_frame = Vec::new();
        while let Some(p) = self.points.front() {
            if p.frame_index > index {
                break;
            }
            let p = self.points.pop_front().expect("a front");
            if p.frame_index == index {
                of_frame.push(p);
            }
        }
        Ok(Some(of_frame))
    }

    fn pending_t_s(&self) -> Option<f64> {
        self.frames.get(self.next).map(|f| f.1)
    }

    /// The median interval between consecutive frames, seconds.
    fn median_interval_s(&self) -> Option<f64> {
        let mut d: Vec<f64> = self
            .frames
            .windows(2)
            .map(|w| w[1].1 - w[0].1)
            .filter(|d| *d > 0.0)
            .collect();
        if d.is_empty() {
            return None;
        }
        d.sort_by(f64::total_cmp);
        Some(d[d.len() / 2])
    }
}

/// Fuses logged camera runs (`runs`: site camera index, run id) of one period from their
/// track boxes, and logs the fused run.
fn fuse_logged_runs(
    store: &mut Store,
    site: &SiteCameras,
    site_path: &Path,
    runs: &[(usize, i64)],
    period_start_unix_s: f64,
    motion_only: bool,
) -> Result<FusedRunOutcome> {
    let fusion_cameras: Vec<FusionCamera> = runs
        .iter()
        .map(|&(i, _)| {
            let c = &site.cameras[i];
            FusionCamera {
                camera_id: c.id.clone(),
                model: c.model.clone(),
                image_size_px: [c.camera.width_px, c.camera.height_px],
            }
        })
        .collect();
    let reference = runs
        .iter()
        .position(|&(i, _)| i == site.reference)
        .unwrap_or(0);
    let fusion_params = FusionParams {
        reference_camera: reference,
        // Motion blobs are classed by pixel size; fusion knows each camera's scale.
        classify_by_size: motion_only,
        calibration_std_by_camera_px: runs
            .iter()
            .map(|&(i, _)| site.cameras[i].calibration_std_px)
            .collect(),
        ..FusionParams::default()
    };
    let tracker_params = TrackerParams::default();
    let mut logged = Vec::new();
    for &(i, run_id) in runs {
        let offset_s = site.cameras[i].time_offset_s - period_start_unix_s;
        logged.push(LoggedFrames::load(
            store,
            run_id,
            offset_s,
            FRAMES_PER_READ,
        )?);
    }
    let interval_s = logged
        .iter()
        .filter_map(LoggedFrames::median_interval_s)
        .min_by(f64::total_cmp)
        .unwrap_or(0.04);
    let tolerance_s = 0.5 * interval_s;
    let pause_s = PAUSE_FRAMES * interval_s;
    // The member ids are the objects' log ids (unique over cameras and segments); the
    // members are logged with the camera run's own track ids.
    let mut track_ids: HashMap<(usize, u64), String> = HashMap::new();

    let mut fused: Vec<FusedTrackPoint> = Vec::new();
    let mut tracker = GroundTracker::new(tracker_params.clone());
    let mut segment: Vec<FusedTrackPoint> = Vec::new();
    let mut id_base = 0u64;
    let mut last_t_s: Option<f64> = None;
    let end_segment = |tracker: &GroundTracker,
                       segment: &mut Vec<FusedTrackPoint>,
                       fused: &mut Vec<FusedTrackPoint>,
                       id_base: &mut u64| {
        tracker.smooth(segment);
        let base = *id_base;
        for p in segment.iter_mut() {
            p.fused_id += base;
            *id_base = (*id_base).max(p.fused_id);
        }
        fused.append(segment);
    };
    while let Some(t_min) = logged
        .iter()
        .filter_map(LoggedFrames::pending_t_s)
        .min_by(f64::total_cmp)
    {
        if last_t_s.is_some_and(|t| t_min - t > pause_s) {
            end_segment(&tracker, &mut segment, &mut fused, &mut id_base);
            tracker = GroundTracker::new(tracker_params.clone());
        }
        last_t_s = Some(t_min);
        let mut observations = Vec::new();
        for (cam, frames) in logged.iter_mut().enumerate() {
            if !frames
                .pending_t_s()
                .is_some_and(|t| t - t_min <= tolerance_s)
            {
                continue;
            }
            let points = frames.take_next(store)?.unwrap_or_default();
            for p in &points {
                let class: RoadUserClass = p.class.parse().map_err(|e| {
                    OrchestrateError::Internal(format!("a logged class {:?}: {e}", p.class))
                })?;
                let track_id = p.object_id as u64;
                track_ids
                    .entry((cam, track_id))
                    .or_insert_with(|| p.track_id.clone());
                observations.push(Observation {
                    camera: cam,
                    track_id,
                    class,
                    left_px: p.left_px,
                    top_px: p.top_px,
                    width_px: p.width_px,
                    height_px: p.height_px,
                    heading_rad: tracker.heading_of_member((cam, track_id)),
                });
            }
        }
        let points = fuse_frame(&fusion_cameras, &observations, None, &fusion_params)
            .with_context(|| format!("fusing the frames at t = {t_min:.3} s"))?;
        segment.extend(tracker.update(t_min, &points.points));
    }
    end_segment(&tracker, &mut segment, &mut fused, &mut id_base);

    let inputs: Vec<FusedInputRun<'_>> = runs
        .iter()
        .map(|&(i, run_id)| FusedInputRun {
            camera: &site.cameras[i].id,
            run_id,
            time_offset_s: site.cameras[i].time_offset_s,
        })
        .collect();
    log_fused_run(
        store,
        &FusedRunSource {
            site: &site.site,
            source_path: &site_path.display().to_string(),
            inputs: &inputs,
            reference,
            fusion: &fusion_params,
            tracker: &tracker_params,
            start_unix_s: period_start_unix_s,
        },
        fused,
        |cam, track| {
            track_ids
                .get(&(cam, track))
                .cloned()
                .unwrap_or_else(|| track.to_string())
        },
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crosswatch_schema::{
        FrameEvent, NewRun, PixelBox, PointSource, RunKind, TrackPointEvent, VideoBatch,
    };
    use crosswatch_store::RunState;

    /// Read a chunk at a time, a run's frames give exactly the track points the log holds
    /// for each frame, in order, whatever the chunk (frames without points included).
    #[test]
    fn logged_frames_read_in_chunks_give_every_frames_points() {
        let dir = std::env::temp_dir().join(format!("crosswatch-logged-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let mut store = Store::open(&dir).expect("a store");
        let run = NewRun {
            kind: RunKind::IngestVideo,
            site: "s".into(),
            camera: Some("cam1".into()),
            source_path: "rtsp://camera".into(),
            content_sha256: "abc".into(),
            params_json: "{}".into(),
            software_version: "test".into(),
        };
        let RunState::New { run_id } = store.begin_run(&run, "{}").expect("begin") else {
            panic!("a new run")
        };
        let mut batch = VideoBatch::default();
        // Frame f has f % 4 points (tracks 0..f % 4); frames 10..14 are not logged.
        for f in (0..40u64).filter(|f| !(10..14).contains(f)) {
            batch.frames.push(FrameEvent {
                frame_index: f,
                t_s: f as f64 / 25.0,
            });
            for track in 0..f % 4 {
                batch.track_points.push(TrackPointEvent {
                    track_id: format!("0.{track}"),
                    class: RoadUserClass::Pedestrian,
                    frame_index: f,
                    t_s: f as f64 / 25.0,
                    bbox: PixelBox {
                        left_px: 10.0 * track as f64,
                        top_px: f as f64,
                        width_px: 5.0,
                        height_px: 15.0,
                    },
                    foot_u_px: 12.5,
                    foot_v_px: f as f64 + 15.0,
                    source: PointSource::Cnn,
                });
            }
        }
        store.append_video_batch(run_id, &batch).expect("append");
        let expected: Vec<Vec<(String, u64, f64)>> = store
            .frame_times_of_run(run_id)
            .expect("frames")
            .into_iter()
            .map(|(index, _)| {
                store
                    .track_points_of_frame(run_id, index)
                    .expect("points")
                    .into_iter()
                    .map(|p| (p.track_id, p.frame_index, p.left_px))
                    .collect()
            })
            .collect();
        assert_eq!(expected.len(), 36);
        assert_eq!(expected.iter().map(Vec::len).sum::<usize>(), 54);
        for frames_per_read in [1, 3, 7, 36, 1500] {
            let mut frames = LoggedFrames::load(&store, run_id, 100.0, frames_per_read)
                .expect("the run's frames");
            let mut got = Vec::new();
            while let Some(t_s) = frames.pending_t_s() {
                assert!(t_s >= 100.0, "the offset is applied");
                let points = frames.take_next(&store).expect("a read").expect("a frame");
                got.push(
                    points
                        .into_iter()
                        .map(|p| (p.track_id, p.frame_index, p.left_px))
                        .collect::<Vec<_>>(),
                );
            }
            assert!(frames.take_next(&store).expect("a read").is_none());
            assert_eq!(got, expected, "{frames_per_read} frames per read");
        }
        drop(store);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
