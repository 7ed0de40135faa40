//! Every camera of a site in parallel, fused on the ground plane.
//!
//! - **Per camera** (one named thread each): decode → detect → track, exactly as a
//!   one-camera ingest does (same pipeline, same run parameters, so the per-camera
//!   run is the very run a single-camera ingest of that video would log; an already
//!   completed one is reused, not duplicated).
//! - **Alignment**: a frame's site time is its video time + the camera's
//!   `time_offset_s`. The main thread repeatedly takes the earliest pending frame over
//!   all cameras and groups with it every camera's pending frame within half a frame
//!   period. A camera that has ended or dropped a frame is simply absent from a group:
//!   nobody waits for it.
//! - **Frame rates**: all videos must have the same frame rate (after each camera
//!   file's `fps` override), or the job refuses them, naming both — unless a target
//!   frame rate decimates every camera to about that rate; then frames are grouped
//!   with the tolerance of half its period.
//! - **Fusion**: per group, the cameras' track boxes become observations for
//!   `crosswatch_fusion::fuse_frame` (with the grey frames for its template search),
//!   whose ground points feed one `GroundTracker`. The fused run (kind `ingest_video`,
//!   camera NULL) logs the fused objects, their world points (sigma 1 when several
//!   cameras saw the object, cameras = their ids; points the tracker only predicted
//!   through a miss are logged with sigma 0 and no camera, only between two
//!   observations) and which per-camera track is part of which fused object.
//!   `positions` then takes the fused run's points in place of its inputs'
//!   single-view points.

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::path::{Path, PathBuf};
use std::sync::mpsc::{Receiver, sync_channel};

use crosswatch_fusion::{
    FinishedTracks, FusedTrackPoint, FusionCamera, FusionParams, GrayImage, GroundTracker,
    Observation, TrackerParams, finish_tracks, fuse_frame,
};
use crosswatch_geometry::{CameraFile, CameraSource, LoggedCalibration, SiteCameras};
use crosswatch_ingest::decode::DecodedStream;
use crosswatch_ingest::pipeline::{FrameOutput, Pipeline};
use crosswatch_schema::{
    NewRun, RoadUserClass, RunKind, SOFTWARE_VERSION, VideoBatch, WorldPointEvent, layout,
};
use crosswatch_store::{
    AppendOutcome, FusedMember, FusedObject, FusionInput, RunOutcome, RunState, Store,
};
use serde::Serialize;

use crate::camera_ingest::{
    IngestOptions, VideoRunParams, add_frame, check_frame_size, check_names, error_chain,
    params_json, run_begun_under_an_earlier_calibration,
};
use crate::error::{Context, OrchestrateError, Result, invalid};
use crate::progress::Progress;
use crate::store_config::StoreConfig;

/// What one camera of a site ingest logged.
#[derive(Debug, Clone, Serialize)]
pub struct CameraSummary {
    pub camera: String,
    pub run_id: i64,
    pub frames: u64,
    pub track_points: u64,
    pub world_points: u64,
    /// Track points this ingest left out: their decision point does not map to the
    /// ground (above the horizon, behind the camera).
    pub unmappable_points: u64,
    /// Boxes of this camera that fusion left out for the same reason (counted again when
    /// a completed camera run is replayed for fusion).
    pub unfused_boxes: u64,
}

/// What a site ingest logged: the fused run and each camera's run.
#[derive(Debug, Clone, Serialize)]
pub struct SiteIngestSummary {
    pub fused_run_id: i64,
    /// false: the fused run was already in the log (nothing added).
    pub added: bool,
    pub fused_objects: usize,
    pub fused_world_points: u64,
    /// Fused tracks merged into others: one road user whose views per-frame fusion had
    /// split in two ([`crosswatch_fusion::merge_duplicate_tracks`]).
    pub merged_tracks: usize,
    /// Fused tracks dropped: working cameras that should have seen them, with nothing
    /// to hide them, did not ([`crosswatch_fusion::drop_contradicted_tracks`]).
    pub dropped_tracks: usize,
    /// Predicted fused points not logged: another track observed the road user there
    /// ([`crosswatch_fusion::drop_shadowed_predictions`]).
    pub shadowed_points: usize,
    pub cameras: Vec<CameraSummary>,
}

/// A processed frame of one camera, with its grey picture for the template search.
struct CameraFrame {
    out: FrameOutput,
    grey: Vec<u8>,
}

/// One camera's state on the main thread.
struct CameraRun {
    id: String,
    run_id: i64,
    /// `None`: the run was already complete in the log; nothing is appended.
    resume_after: Option<Option<u64>>,
    calibration_id: i64,
    start_unix_s: f64,
    time_offset_s: f64,
    camera: CameraFile,
    batch: VideoBatch,
    batch_frames: usize,
    frames: u64,
    /// Track points left out: their decision point does not map to the ground.
    unmappable_points: u64,
    /// Boxes fusion left out: their decision point does not map to the ground.
    unfused_boxes: u64,
    receiver: Option<Receiver<Result<CameraFrame>>>,
    pending: Option<CameraFrame>,
    width_px: usize,
    height_px: usize,
    last_grey: Vec<u8>,
    thread: Option<std::thread::JoinHandle<()>>,
}

/// The fused run's parameters (its identity, with its inputs' event digests).
#[derive(Debug, Serialize)]
struct FusedRunParams<'a> {
    camera_runs: Vec<String>,
    reference_camera: &'a str,
    time_offsets_s: Vec<f64>,
    fusion: &'a FusionParams,
    tracker: &'a TrackerParams,
    start_unix_s: f64,
}

/// Ingests every camera of the site file `site_path` and fuses them.
pub fn ingest_site(
    config: &StoreConfig,
    site_path: &Path,
    options: &IngestOptions,
    progress: &dyn Progress,
) -> Result<SiteIngestSummary> {
    let site = SiteCameras::load(site_path)?;
    layout::validate_site_name(&site.site)
        .with_context(|| format!("{}: site", site_path.display()))?;
    if options.batch_frames == 0 {
        return invalid("--batch-frames must be at least 1");
    }
    let model_sha256 = options.detector.model_sha256()?;
    let videos = site
        .cameras
        .iter()
        .map(|cam| match &cam.source {
            CameraSource::Video(path) => Ok(path.clone()),
            CameraSource::Stream(_) => invalid(format!(
                "{}: camera {:?} is a live stream; `crosswatch watch {}` ingests live cameras",
                site_path.display(),
                cam.id,
                site_path.display()
            )),
        })
        .collect::<Result<Vec<PathBuf>>>()?;

    // Open every video before anything is logged, and check sizes and frame rates.
    let mut streams = Vec::new();
    for (cam, video) in site.cameras.iter().zip(&videos) {
        check_names(&cam.camera)?;
        let params = options.pipeline_params(cam.camera.fps_override)?;
        let stream = DecodedStream::spawn(video, &params.decode)
            .with_context(|| format!("{}: camera {:?}", site_path.display(), cam.id))?;
        check_frame_size(
            video.display(),
            (stream.width_px(), stream.height_px()),
            &cam.camera,
        )?;
        streams.push((stream, params));
    }
    let first_fps = streams[0].0.source_fps();
    if options.fps.is_none() {
        for (i, (s, _)) in streams.iter().enumerate().skip(1) {
            if (s.source_fps() - first_fps).abs() > 1e-3 * first_fps {
                return invalid(format!(
                    "{}: cameras {:?} ({}) and {:?} ({}) have different frame rates ({first_fps} and {} fps); \
                     give --fps R to decimate every camera to about R fps and align by timestamp",
                    site_path.display(),
                    site.cameras[0].id,
                    videos[0].display(),
                    site.cameras[i].id,
                    videos[i].display(),
                    s.source_fps()
                ));
            }
        }
    }
    let common_fps = options.fps.map_or(first_fps, |f| f.min(first_fps));
    let tolerance_s = 0.5 / common_fps;

    let mut store = config.open()?;
    let mut cameras: Vec<CameraRun> = Vec::new();
    progress.set_total(Some(
        streams
            .iter()
            .map(|(s, _)| s.frame_count().unwrap_or(0))
            .sum::<u64>(),
    ));
    progress.message(&format!("{} cameras", site.cameras.len()));
    for ((cam, video), (stream, params)) in site.cameras.iter().zip(&videos).zip(streams) {
        let calibration_json = LoggedCalibration::from_camera_file(&cam.camera)?.to_json();
        let (calibration, _) = store.append_calibration(&site.site, &cam.id, &calibration_json)?;
        let cam_start_unix_s = options.start_unix_s + cam.time_offset_s;
        let run_params = |calibration_id| VideoRunParams {
            pipeline: &params,
            model_sha256: model_sha256.as_deref(),
            calibration_id,
            start_unix_s: cam_start_unix_s,
            max_frames: options.max_frames,
        };
        let run = run_params(calibration.calibration_id).run(&site.site, &cam.id, video)?;
        // As for one camera: after a calibration change, the run begun under the earlier
        // calibration continues instead of logging its frames again.
        let run = run_begun_under_an_earlier_calibration(
            &store,
            &site.site,
            &cam.id,
            calibration.calibration_id,
            run,
            |id| params_json(&run_params(id)),
        )?;
        let build = crate::camera_ingest::build_json(model_sha256.as_deref())?;
        let (run_id, resume_after) = match store.begin_run(&run, &build)? {
            RunState::Completed { run_id } => (run_id, None),
            RunState::New { run_id } => (run_id, Some(None)),
            RunState::Incomplete {
                run_id,
                last_frame_index,
                ..
            } => (run_id, Some(last_frame_index)),
        };
        let detector = options.detector.build(&params)?;
        let (sender, receiver) = sync_channel::<Result<CameraFrame>>(4);
        let max_frames = options.max_frames;
        let video = video.clone();
        let mut stream = stream;
        let thread = std::thread::Builder::new()
            .name(format!("camera:{}", cam.id))
            .spawn(move || {
                let work = || -> Result<()> {
                    let mut pipeline = Pipeline::new(detector, params)?;
                    let mut processed = 0u64;
                    while let Some(frame) = stream.recv()? {
                        if max_frames.is_some_and(|m| processed >= m) {
                            return Ok(()); // stopped early: nothing to judge
                        }
                        let out = pipeline.process(&frame)?;
                        processed += 1;
                        let grey = frame.grey_bytes()?;
                        if sender.send(Ok(CameraFrame { out, grey })).is_err() {
                            return Ok(()); // the main thread stopped
                        }
                    }
                    // A video that ends before its container says it should is an error
                    // naming the file, not a short run that looks whole.
                    stream.finish()?.check(&video)?;
                    Ok(())
                };
                if let Err(e) = work() {
                    let _ = sender.send(Err(e));
                }
            })
            .map_err(|e| {
                OrchestrateError::Internal(format!(
                    "starting the thread of camera {:?}: {e}",
                    cam.id
                ))
            })?;
        cameras.push(CameraRun {
            id: cam.id.clone(),
            run_id,
            resume_after,
            calibration_id: calibration.calibration_id,
            start_unix_s: cam_start_unix_s,
            time_offset_s: cam.time_offset_s,
            camera: cam.camera.clone(),
            batch: VideoBatch::default(),
            batch_frames: options.batch_frames,
            frames: 0,
            unmappable_points: 0,
            unfused_boxes: 0,
            receiver: Some(receiver),
            pending: None,
            width_px: cam.camera.width_px as usize,
            height_px: cam.camera.height_px as usize,
            last_grey: vec![0; cam.camera.width_px as usize * cam.camera.height_px as usize],
            thread: Some(thread),
        });
    }

    let fusion_cameras: Vec<FusionCamera> = site
        .cameras
        .iter()
        .map(|c| FusionCamera {
            camera_id: c.id.clone(),
            model: c.model.clone(),
            image_size_px: [c.camera.width_px, c.camera.height_px],
        })
        .collect();
    let fusion_params = FusionParams {
        reference_camera: site.reference,
        // Motion blobs are classed by pixel size; fusion knows each camera's scale.
        classify_by_size: model_sha256.is_none(),
        calibration_std_by_camera_px: site.cameras.iter().map(|c| c.calibration_std_px).collect(),
        ..FusionParams::default()
    };
    let tracker_params = TrackerParams::default();
    let mut tracker = GroundTracker::new(tracker_params.clone());
    let mut fused: Vec<FusedTrackPoint> = Vec::new();

    let outcome: Result<()> = (|| {
        for c in &mut cameras {
            refill(c)?;
        }
        while let Some(t_min) = cameras
            .iter()
            .filter_map(|c| c.pending.as_ref().map(|f| c.time_offset_s + f.out.t_s))
            .min_by(f64::total_cmp)
        {
            let group: Vec<usize> = (0..cameras.len())
                .filter(|&i| {
                    let c = &cameras[i];
                    c.pending
                        .as_ref()
                        .is_some_and(|f| c.time_offset_s + f.out.t_s - t_min <= tolerance_s)
                })
                .collect();
            let mut observations = Vec::new();
            for &i in &group {
                let c = &mut cameras[i];
                let frame = c.pending.take().ok_or_else(|| {
                    OrchestrateError::Internal("a grouped camera has no frame".into())
                })?;
                for p in &frame.out.track_points {
                    observations.push(Observation {
                        camera: i,
                        track_id: p.track_id,
                        class: p.class,
                        left_px: f64::from(p.left_px),
                        top_px: f64::from(p.top_px),
                        width_px: f64::from(p.width_px),
                        height_px: f64::from(p.height_px),
                        heading_rad: tracker.heading_of_member((i, p.track_id)),
                    });
                }
                log_camera_frame(&mut store, c, &frame.out)?;
                c.last_grey = frame.grey;
            }
            let images: Vec<GrayImage<'_>> = cameras
                .iter()
                .map(|c| GrayImage {
                    width_px: c.width_px,
                    height_px: c.height_px,
                    data: &c.last_grey,
                })
                .collect();
            let points = fuse_frame(
                &fusion_cameras,
                &observations,
                Some(&images),
                &fusion_params,
            )
            .with_context(|| format!("fusing the frames at t = {t_min:.3} s"))?;
            for &i in &points.unmapped {
                cameras[observations[i].camera].unfused_boxes += 1;
            }
            fused.extend(tracker.update(t_min, &points.points));
            progress.advance(group.len() as u64);
            for &i in &group {
                refill(&mut cameras[i])?;
            }
        }
        Ok(())
    })();
    progress.finish();
    // Stop the camera threads (dropping the receivers ends their sends).
    for c in &mut cameras {
        c.receiver = None;
        if let Some(t) = c.thread.take() {
            let _ = t.join();
        }
    }
    // Per-camera runs: what was processed is committed either way.
    for c in &mut cameras {
        if c.resume_after.is_some() {
            store.append_video_batch(c.run_id, &std::mem::take(&mut c.batch))?;
        }
    }
    if let Err(e) = outcome {
        for c in &cameras {
            if c.resume_after.is_some() {
                store.finish_run(c.run_id, RunOutcome::Failed, &error_chain(&e))?;
            }
        }
        store.seal()?;
        return Err(e.context("the per-camera runs are incomplete: their frames before the failure are committed; nothing fused was logged"));
    }
    for c in &cameras {
        if c.resume_after.is_some() {
            store.finish_run(
                c.run_id,
                RunOutcome::Completed,
                &format!("{} frames", c.frames),
            )?;
        }
    }
    // The log is written after the last frame: every point can use later measurements.
    tracker.smooth(&mut fused);
    let inputs: Vec<FusedInputRun<'_>> = cameras
        .iter()
        .map(|c| FusedInputRun {
            camera: &c.id,
            run_id: c.run_id,
            time_offset_s: c.time_offset_s,
        })
        .collect();
    let fused_run = log_fused_run(
        &mut store,
        &FusedRunSource {
            site: &site.site,
            source_path: &site_path.display().to_string(),
            inputs: &inputs,
            reference: site.reference,
            fusion: &fusion_params,
            tracker: &tracker_params,
            start_unix_s: options.start_unix_s,
        },
        fused,
        |_, track| track.to_string(),
    )?;
    store.seal()?;
    summary(&store, &cameras, fused_run)
}

/// A camera run a fused run combines (in fusion camera order).
pub(crate) struct FusedInputRun<'a> {
    pub camera: &'a str,
    pub run_id: i64,
    pub time_offset_s: f64,
}

/// Where a fused run's points came from: its inputs and parameters.
pub(crate) struct FusedRunSource<'a> {
    pub site: &'a str,
    pub source_path: &'a str,
    pub inputs: &'a [FusedInputRun<'a>],
    /// Index of the reference camera in `inputs`.
    pub reference: usize,
    pub fusion: &'a FusionParams,
    pub tracker: &'a TrackerParams,
    /// The fused points' times are seconds after this.
    pub start_unix_s: f64,
}

/// What logging a fused run did.
pub(crate) struct FusedRunOutcome {
    pub run: AppendOutcome,
    /// What the passes after the last frame did.
    pub finished: FinishedTracks,
}

/// Logs fused track points (already smoothed) as a fused run, finished
/// ([`crosswatch_fusion::finish_tracks`]), in time order. `member_track_id(camera, track)` is the
/// per-camera run's own id of a member track.
pub(crate) fn log_fused_run(
    store: &mut Store,
    source: &FusedRunSource<'_>,
    mut fused: Vec<FusedTrackPoint>,
    member_track_id: impl Fn(usize, u64) -> String,
) -> Result<FusedRunOutcome> {
    // One road user split in two is one object; false tracks and predictions where another
    // track observes the road user go.
    let finished = finish_tracks(&mut fused, source.tracker);
    // A track confirmed late reports its earlier points then: log in time order.
    fused.sort_by(|a, b| a.t_s.total_cmp(&b.t_s).then(a.fused_id.cmp(&b.fused_id)));
    let params = FusedRunParams {
        camera_runs: source
            .inputs
            .iter()
            .map(|c| format!("{}:{}", c.camera, c.run_id))
            .collect(),
        reference_camera: source.inputs[source.reference].camera,
        time_offsets_s: source.inputs.iter().map(|c| c.time_offset_s).collect(),
        fusion: source.fusion,
        tracker: source.tracker,
        start_unix_s: source.start_unix_s,
    };
    let run = append_fused(store, source, &params, &fused, member_track_id)?;
    Ok(FusedRunOutcome { run, finished })
}

/// Receives the camera's next frame (None when its thread has ended).
fn refill(c: &mut CameraRun) -> Result<()> {
    c.pending = match c.receiver.as_ref().map(|r| r.recv()) {
        Some(Ok(Ok(frame))) => Some(frame),
        Some(Ok(Err(e))) => return Err(e.context(format!("camera {:?}", c.id))),
        Some(Err(_)) | None => {
            c.receiver = None;
            None
        }
    };
    Ok(())
}

fn log_camera_frame(store: &mut Store, c: &mut CameraRun, out: &FrameOutput) -> Result<()> {
    c.frames += 1;
    let Some(after) = c.resume_after else {
        return Ok(()); // completed before: already in the log
    };
    if after.is_some_and(|a| out.frame_index <= a) {
        return Ok(()); // replayed: already in the log
    }
    c.unmappable_points += add_frame(
        &mut c.batch,
        out,
        c.start_unix_s,
        &c.camera,
        c.calibration_id,
        "",
    );
    if c.batch.frames.len() >= c.batch_frames {
        store.append_video_batch(c.run_id, &std::mem::take(&mut c.batch))?;
    }
    Ok(())
}

fn append_fused(
    store: &mut Store,
    source: &FusedRunSource<'_>,
    params: &FusedRunParams<'_>,
    fused: &[FusedTrackPoint],
    member_track_id: impl Fn(usize, u64) -> String,
) -> Result<AppendOutcome> {
    let cameras = source.inputs;
    // Class of a fused object: the most frequent over its points (ties: the name
    // first in alphabetical order).
    let mut classes: BTreeMap<u64, BTreeMap<RoadUserClass, u64>> = BTreeMap::new();
    let mut members: BTreeMap<(u64, usize, u64), (f64, f64, u64)> = BTreeMap::new();
    // Predictions bridge a miss only when the object is seen again: the predicted tail
    // after an object's last observation (a track coasting before it is dropped) is not
    // logged, so that a departed road user leaves no trail of guessed positions.
    let mut last_seen_s: HashMap<u64, f64> = HashMap::new();
    for p in fused.iter().filter(|p| !p.predicted) {
        let e = last_seen_s.entry(p.fused_id).or_insert(p.t_s);
        *e = e.max(p.t_s);
    }
    let mut points = Vec::with_capacity(fused.len());
    for p in fused {
        if p.predicted && last_seen_s.get(&p.fused_id).is_none_or(|&t| p.t_s > t) {
            continue;
        }
        *classes
            .entry(p.fused_id)
            .or_default()
            .entry(p.class)
            .or_default() += 1;
        let t_s = params.start_unix_s + p.t_s;
        let ids: BTreeSet<&str> = if p.predicted {
            BTreeSet::new()
        } else {
            p.members
                .iter()
                .map(|&(cam, _)| cameras[cam].camera)
                .collect()
        };
        if !p.predicted {
            for &(cam, track) in &p.members {
                let e = members
                    .entry((p.fused_id, cam, track))
                    .or_insert((t_s, t_s, 0));
                e.0 = e.0.min(t_s);
                e.1 = e.1.max(t_s);
                e.2 += 1;
            }
        }
        points.push(WorldPointEvent {
            track_id: p.fused_id.to_string(),
            t_s,
            x_m: p.x_m,
            y_m: p.y_m,
            sigma: if p.predicted { 0.0 } else { p.sigma },
            cameras: ids.into_iter().collect::<Vec<_>>().join(","),
            calibration_id: None,
        });
    }
    let objects: Vec<FusedObject> = classes
        .iter()
        .map(|(id, counts)| {
            let (&class, _) = counts
                .iter()
                .max_by(|a, b| a.1.cmp(b.1).then(b.0.as_str().cmp(a.0.as_str())))
                .expect("an object has points");
            FusedObject {
                track_id: id.to_string(),
                class,
            }
        })
        .collect();
    let members: Vec<FusedMember> = members
        .into_iter()
        .map(
            |((fused_id, cam, track), (first_t_s, last_t_s, n))| FusedMember {
                fused_track_id: fused_id.to_string(),
                camera_run_id: cameras[cam].run_id,
                member_track_id: member_track_id(cam, track),
                first_t_s,
                last_t_s,
                points: n,
            },
        )
        .collect();
    let inputs: Vec<FusionInput> = cameras
        .iter()
        .enumerate()
        .map(|(i, c)| FusionInput {
            camera_run_id: c.run_id,
            camera: c.camera.to_owned(),
            time_offset_s: c.time_offset_s,
            is_reference: i == source.reference,
        })
        .collect();
    let content: String = cameras
        .iter()
        .map(|c| store.run_digest(c.run_id).map(|d| d.sha256))
        .collect::<std::result::Result<Vec<_>, _>>()?
        .join(",");
    let run = NewRun {
        kind: RunKind::IngestVideo,
        site: source.site.to_owned(),
        camera: None,
        source_path: source.source_path.to_owned(),
        content_sha256: crosswatch_schema::sha256_hex(content.as_bytes()),
        params_json: params_json(params)?,
        software_version: SOFTWARE_VERSION.to_owned(),
    };
    Ok(store.append_fused_run(&run, &inputs, &objects, &points, &members)?)
}

fn summary(
    store: &Store,
    cameras: &[CameraRun],
    fused: FusedRunOutcome,
) -> Result<SiteIngestSummary> {
    let FusedRunOutcome { run, finished } = fused;
    let (fused_run_id, added) = match run {
        AppendOutcome::Added { run_id, .. } => (run_id, true),
        AppendOutcome::AlreadyPresent { run_id } => (run_id, false),
    };
    let fused_digest = store.run_digest(fused_run_id)?;
    let mut per_camera = Vec::new();
    for c in cameras {
        let d = store.run_digest(c.run_id)?;
        per_camera.push(CameraSummary {
            camera: c.id.clone(),
            run_id: c.run_id,
            frames: d.frames,
            track_points: d.track_points,
            world_points: d.world_points,
            unmappable_points: c.unmappable_points,
            unfused_boxes: c.unfused_boxes,
        });
    }
    let fused_objects = store
        .world_points_of_run(fused_run_id)?
        .iter()
        .map(|p| p.object_id)
        .collect::<BTreeSet<_>>()
        .len();
    Ok(SiteIngestSummary {
        fused_run_id,
        added,
        fused_objects,
        fused_world_points: fused_digest.world_points,
        merged_tracks: finished.merged_tracks,
        dropped_tracks: finished.dropped_tracks,
        shadowed_points: finished.shadowed_points,
        cameras: per_camera,
    })
}
