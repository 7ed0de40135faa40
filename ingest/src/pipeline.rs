//! One camera's video-to-tracks pipeline: detect every k frames, refine, track (DESIGN §2
//! steps 2–4).
//!
//! [`Pipeline::process`] takes the frames of one camera in order (as [`crate::decode`] delivers
//! them, after start frame and decimation) and returns, per frame, the raw detections, the
//! refined ones (detection frames only) and the reported track points. Frame `n` of the
//! pipeline (counting the frames given to `process`, from 0) is a detection frame when
//! n mod `detect_every` = 0.
//!
//! Without a detector ([`Pipeline::new`] with `None`) the detections are the pipeline's own
//! foreground regions classified by [`crate::refine::detections_from_regions`] (the motion
//! detector, sharing the pipeline's background model rather than running a second one).
//!
//! Every frame updates the background model (MOG2) and, for the tracker, its cleaned
//! foreground mask; detection frames also run the detector, the region extraction and the box
//! refinement.
//!
//! **Overlapped detection and background model**: [`Pipeline::push`] / [`Pipeline::finish`]
//! run the detector on a worker thread named `detect` and the background model on one named
//! `mog2`, both up to `detect_every` frames ahead of the tracking: every frame goes to the
//! `mog2` worker as soon as it arrives (MOG2 update, cleaned foreground mask, the tracker's
//! grey frame, and the foreground regions on detection frames when box replacement or the
//! motion detector needs them) and comes back with them through a bounded channel, in frame
//! order; a detection frame also goes to the `detect` worker. The pipeline's own thread only
//! tracks (KLT, association, re-detection), so on two cores the CNN, the background model
//! and the tracking proceed in parallel. Outputs come out in frame order, up to
//! `detect_every` frames after their frame went in. A YOLOX detection depends only on its
//! frame and the background model only on the frames before it, never on the tracking, and
//! [`Pipeline::process`] runs the same code on one thread, so the outputs are exactly those
//! of [`Pipeline::process`], whatever the thread timing (a test checks it).
//! [`Pipeline::stage_times`] says where the time went.
//!
//! **Determinism**: the output depends only on the parameters, the detector and the frames
//! given since the pipeline was created, in order: there is no randomness, no clock (stage
//! timings are measured, never used), no environment, and ties are broken by index. OpenCV's and ONNX Runtime's CPU kernels give
//! the same result for the same input with the same libraries on the same machine (a test
//! checks two runs over 60 frames of PETS for equality); other library versions or CPUs may
//! differ in the last bits, so a resume must run the same software, which a run's identity
//! (content hash + parameters + software version) pins. A resumed ingest relies on this: it
//! replays the video from the start without writing until it reaches its checkpoint, and the
//! replayed frames produce exactly the outputs that were committed before. (State such as the
//! background model and track ids cannot be restored from a checkpoint otherwise.)
//!
//! **Measured** (PETS 2009 S2.L1 View 001, all 795 frames, YOLOX-nano, defaults with
//! `fps_override` = 7, pedestrian track points against the MOTChallenge ground truth at
//! IoU ≥ 0.5): MOTA 0.812, IDF1 0.761, precision 0.926, recall 0.889, 29 identity switches,
//! ≈ 40–75 frames/s in the dev profile on 2 cores (the test
//! `pipeline_tracks_the_pets_pedestrians_above_the_baseline`). The baseline of a greedy IoU
//! tracker on the same detections: MOTA 0.636, IDF1 0.459.

use std::path::Path;
use std::sync::mpsc::{Receiver, SyncSender, sync_channel};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use opencv::core::{Mat, MatTraitConst};
use serde::{Deserialize, Serialize};

use crate::decode::DecodeParams;
use crate::detect::{DetectTimes, Detection, Detector, YoloxDetector};
use crate::error::{IngestError, Result};
use crate::refine::{
    ForegroundRegion, MotionParams, RefineParams, Refiner, detections_from_regions,
    refine_detections,
};
use crate::track::{TrackParams, TrackPoint, Tracker, gray_frame};
use crate::video::Frame;

/// Every knob of the pipeline. Serialises to JSON for a run's `parameters`; missing fields take
/// their defaults.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PipelineParams {
    /// Detect (and refine) every this many frames (k ≥ 1); KLT tracking in between.
    pub detect_every: u32,
    /// Detections scoring under this are dropped (also the YOLOX threshold, see
    /// [`PipelineParams::yolox_detector`]).
    pub score_threshold: f32,
    /// IoU of per-class non-maximum suppression in the detector.
    pub nms_iou: f32,
    /// Start frame, decimation and frame-rate override of the decoder.
    pub decode: DecodeParams,
    /// Background subtraction and box refinement.
    pub refine: RefineParams,
    /// The motion detector used when no model is given.
    pub motion: MotionParams,
    /// Association, feature tracking, re-detection, track life.
    pub track: TrackParams,
}

impl Default for PipelineParams {
    fn default() -> Self {
        PipelineParams {
            detect_every: 4,
            score_threshold: 0.3,
            nms_iou: 0.45,
            decode: DecodeParams::default(),
            refine: RefineParams::default(),
            motion: MotionParams::default(),
            track: TrackParams::default(),
        }
    }
}

impl PipelineParams {
    /// Checks every range.
    pub fn validate(&self) -> Result<()> {
        if self.detect_every == 0 {
            return Err(IngestError::InvalidParams(
                "detect_every must be ≥ 1".to_string(),
            ));
        }
        for (name, v) in [
            ("score_threshold", self.score_threshold),
            ("nms_iou", self.nms_iou),
        ] {
            if !(0.0..=1.0).contains(&v) {
                return Err(IngestError::InvalidParams(format!(
                    "{name} = {v} must be in [0, 1]"
                )));
            }
        }
        self.decode.validate()?;
        self.refine.validate()?;
        self.track.validate()
    }

    /// A YOLOX detector with these parameters' score threshold and NMS IoU.
    pub fn yolox_detector(&self, ort_lib: &Path, model: &Path) -> Result<YoloxDetector> {
        YoloxDetector::new(ort_lib, model, self.score_threshold, self.nms_iou)
    }
}

/// What the pipeline produced for one frame.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameOutput {
    /// The frame's index in the video.
    pub frame_index: u64,
    /// The frame's timestamp, seconds.
    pub t_s: f64,
    /// The detector's output at or above the score threshold (detection frames; else empty).
    pub detections: Vec<Detection>,
    /// The same detections with refined boxes, in the same order.
    pub refined: Vec<Detection>,
    /// The reported tracks in this frame.
    pub track_points: Vec<TrackPoint>,
    /// Whether this was a detection frame.
    pub detection_frame: bool,
}

/// Cumulative time of each stage of a pipeline, for the benchmark and the ingest summary.
/// (Timing never changes an output.)
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct StageTimes {
    /// MOG2 update (downscale, background model, grey frame for the flow) and the tracker's
    /// grey frame; with [`Pipeline::push`] this runs on the `mog2` thread.
    pub mog2: Duration,
    /// Mask clean-up and foreground regions (on the `mog2` thread with [`Pipeline::push`]),
    /// and box refinement.
    pub regions: Duration,
    /// Waiting for the `mog2` thread ([`Pipeline::push`] only): the part of `mog2` and
    /// `regions` that did not overlap the tracking.
    pub mog2_wait: Duration,
    /// The detector (CNN or motion), as run on its thread; with overlapped detection this
    /// overlaps the other stages.
    pub detect: Duration,
    /// The detector's split into pre-processing, ONNX Runtime and post-processing
    /// (YOLOX only).
    pub detect_split: Option<DetectTimes>,
    /// Waiting for the detection worker (overlapped detection only): the part of `detect`
    /// that did not overlap anything.
    pub detect_wait: Duration,
    /// The tracker: KLT, association, re-detection, track life.
    pub track: Duration,
    /// Frames timed.
    pub frames: u64,
}

impl StageTimes {
    /// Seconds per stage, as JSON: `{"mog2_s": …, "detect_pre_s": …, …, "frames": n}`.
    pub fn to_json(&self) -> serde_json::Value {
        let split = self.detect_split.unwrap_or_default();
        serde_json::json!({
            "mog2_s": self.mog2.as_secs_f64(),
            "regions_s": self.regions.as_secs_f64(),
            "mog2_wait_s": self.mog2_wait.as_secs_f64(),
            "detect_s": self.detect.as_secs_f64(),
            "detect_pre_s": split.pre.as_secs_f64(),
            "detect_network_s": split.network.as_secs_f64(),
            "detect_post_s": split.post.as_secs_f64(),
            "detect_wait_s": self.detect_wait.as_secs_f64(),
            "track_s": self.track.as_secs_f64(),
            "frames": self.frames,
        })
    }
}

/// Detection, refinement and tracking of one camera.
pub struct Pipeline {
    params: PipelineParams,
    detector: Option<Box<dyn Detector + Send>>,
    /// The background model; moved to the `mog2` worker on the first push.
    refiner: Option<Refiner>,
    /// What the background model prepares for each frame.
    needs: Needs,
    tracker: Tracker,
    frames_processed: u64,
    /// The detection worker of [`Pipeline::push`], started on the first push.
    worker: Option<Worker<(u64, Mat), DetectReply>>,
    /// The background-model worker of [`Pipeline::push`], started on the first push.
    mog2_worker: Option<Worker<(u64, Frame), PrepareReply>>,
    /// Frames pushed and not yet processed.
    pending: usize,
    frames_pushed: u64,
    times: StageTimes,
}

/// Detections of one frame, from the detection worker.
type DetectReply = (u64, Result<Vec<Detection>>, Duration, Option<DetectTimes>);

/// A frame back from the background-model worker, with what it prepared.
type PrepareReply = (u64, Frame, Result<Prepared>);

/// What the background model prepares for a frame (see [`prepare`]).
#[derive(Debug, Clone, Copy)]
struct Needs {
    detect_every: u64,
    /// The cleaned foreground mask on frames that are not detection frames.
    mask_between: bool,
    /// Foreground regions on detection frames.
    regions: bool,
}

/// A frame's background-model products, in the order the sequential pipeline made them.
struct Prepared {
    gray: Mat,
    foreground: Option<Mat>,
    regions: Option<Vec<ForegroundRegion>>,
    mog2: Duration,
    regions_time: Duration,
}

/// Updates the background model with frame `seq` and computes what its tracking needs:
/// the gray frame, the foreground mask and (detection frames, when asked for) the regions.
/// The same function serves [`Pipeline::process`] and the `mog2` worker, so both give the
/// same products.
fn prepare(refiner: &mut Refiner, needs: Needs, seq: u64, image: &Mat) -> Result<Prepared> {
    if image.typ() != opencv::core::CV_8UC3 {
        return Err(IngestError::InvalidFrame(format!(
            "pipeline needs 8-bit BGR (CV_8UC3), got OpenCV type {}",
            image.typ()
        )));
    }
    let t = Instant::now();
    refiner.update(image)?;
    let gray = gray_frame(image)?;
    let mog2 = t.elapsed();
    let t = Instant::now();
    let detection_frame = seq.is_multiple_of(needs.detect_every);
    let foreground = if detection_frame || needs.mask_between {
        Some(refiner.foreground_mask()?)
    } else {
        None
    };
    let regions = if detection_frame && needs.regions {
        Some(refiner.regions()?.to_vec())
    } else {
        None
    };
    Ok(Prepared {
        gray,
        foreground,
        regions,
        mog2,
        regions_time: t.elapsed(),
    })
}

/// The background model's parameters: with a detector and box replacement off, nothing
/// asks for foreground regions, so it need not prepare the grey frames of their flow
/// pruning.
fn refine_params(params: &PipelineParams, has_detector: bool) -> RefineParams {
    let mut refine = params.refine.clone();
    if has_detector && !refine.enabled {
        refine.min_flow_px = 0.0;
    }
    refine
}

/// A named thread that turns requests into replies, in order, through bounded channels.
struct Worker<Q, R> {
    requests: Option<SyncSender<Q>>,
    replies: Receiver<R>,
    handle: Option<JoinHandle<()>>,
    name: &'static str,
}

impl<Q: Send + 'static, R: Send + 'static> Worker<Q, R> {
    fn spawn(
        name: &'static str,
        capacity: usize,
        mut work: impl FnMut(Q) -> R + Send + 'static,
    ) -> Result<Self> {
        let (requests, inbox) = sync_channel::<Q>(capacity);
        let (outbox, replies) = sync_channel::<R>(capacity);
        let handle = std::thread::Builder::new()
            .name(name.to_string())
            .spawn(move || {
                for request in inbox {
                    if outbox.send(work(request)).is_err() {
                        return;
                    }
                }
            })
            .map_err(|e| IngestError::Internal(format!("cannot start the {name} thread: {e}")))?;
        Ok(Worker {
            requests: Some(requests),
            replies,
            handle: Some(handle),
            name,
        })
    }

    fn send(&self, request: Q) -> Result<()> {
        let sent = self
            .requests
            .as_ref()
            .is_some_and(|r| r.send(request).is_ok());
        if sent {
            Ok(())
        } else {
            Err(IngestError::Internal(format!(
                "the {} thread is gone",
                self.name
            )))
        }
    }

    fn recv(&self) -> Result<R> {
        self.replies
            .recv()
            .map_err(|_| IngestError::Internal(format!("the {} thread died", self.name)))
    }
}

impl<Q, R> Drop for Worker<Q, R> {
    fn drop(&mut self) {
        // Closing the request channel ends the worker's loop, and dropping the reply
        // channel fails a send it is blocked in; then it can be joined.
        self.requests = None;
        drop(std::mem::replace(&mut self.replies, sync_channel(0).1));
        if let Some(handle) = self.handle.take() {
            let _ = handle.join();
        }
    }
}

impl std::fmt::Debug for Pipeline {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Pipeline")
            .field("params", &self.params)
            .field(
                "has_detector",
                &(self.detector.is_some() || self.worker.is_some()),
            )
            .field("frames_processed", &self.frames_processed)
            .finish_non_exhaustive()
    }
}

impl Pipeline {
    /// A pipeline with `detector` (`None`: motion detection from the background model).
    pub fn new(
        detector: Option<Box<dyn Detector + Send>>,
        params: PipelineParams,
    ) -> Result<Pipeline> {
        params.validate()?;
        let needs = Needs {
            detect_every: u64::from(params.detect_every),
            mask_between: params.track.use_foreground_mask,
            // Regions (connected components, Farnebäck flow) only when they replace boxes or
            // are the detections: with replacement off, the CNN's boxes are kept as they are.
            regions: detector.is_none() || params.refine.enabled,
        };
        Ok(Pipeline {
            refiner: Some(Refiner::new(refine_params(&params, detector.is_some()))?),
            needs,
            tracker: Tracker::new(params.track.clone())?,
            detector,
            params,
            frames_processed: 0,
            worker: None,
            mog2_worker: None,
            pending: 0,
            frames_pushed: 0,
            times: StageTimes::default(),
        })
    }

    /// Starts afresh with the same detector: a new background model and tracker, no
    /// frames, no stage times; the outputs from here on are those of a new pipeline. The
    /// detector (an ONNX Runtime session) and its worker thread are kept, so a live camera
    /// does not load its network again for every run or after every reconnection. Every
    /// pushed frame must have been taken out ([`Pipeline::finish`]) first.
    pub fn restart(&mut self) -> Result<()> {
        if self.pending > 0 {
            return Err(IngestError::Internal(format!(
                "Pipeline::restart with {} frames not finished",
                self.pending
            )));
        }
        let has_detector = self.detector.is_some() || self.worker.is_some();
        self.mog2_worker = None;
        self.refiner = Some(Refiner::new(refine_params(&self.params, has_detector))?);
        self.tracker = Tracker::new(self.params.track.clone())?;
        self.frames_processed = 0;
        self.frames_pushed = 0;
        self.times = StageTimes::default();
        Ok(())
    }

    /// Where the time went so far.
    pub fn stage_times(&self) -> StageTimes {
        self.times
    }

    /// The parameters.
    pub fn params(&self) -> &PipelineParams {
        &self.params
    }

    /// Frames processed so far.
    pub fn frames_processed(&self) -> u64 {
        self.frames_processed
    }

    /// Processes the next frame (8-bit BGR, every frame the same size), running the
    /// detector and the background model on this thread. Not to be mixed with
    /// [`Pipeline::push`].
    pub fn process(&mut self, frame: &Frame) -> Result<FrameOutput> {
        // The detector is on the worker once frames were pushed, even after a restart.
        let pushed = self.frames_pushed > 0 || self.worker.is_some();
        let Some(refiner) = self.refiner.as_mut().filter(|_| !pushed) else {
            return Err(IngestError::Internal(
                "Pipeline::process after Pipeline::push".to_string(),
            ));
        };
        let prepared = prepare(refiner, self.needs, self.frames_processed, &frame.image)?;
        self.process_frame(frame, prepared, None)
    }

    /// Takes the next frame and returns the outputs that are ready, in frame order: frame
    /// n's output comes out when frame n + `detect_every` is pushed (or at
    /// [`Pipeline::finish`]), its background model update having run on the `mog2` worker
    /// thread and its detection (detection frames, with a detector) on the `detect` worker
    /// thread in the meantime. The outputs equal those of [`Pipeline::process`] on the same
    /// frames.
    pub fn push(&mut self, frame: Frame) -> Result<Vec<FrameOutput>> {
        if self.frames_processed > self.frames_pushed {
            return Err(IngestError::Internal(
                "Pipeline::push after Pipeline::process".to_string(),
            ));
        }
        let lookahead = self.params.detect_every as usize;
        let detection_frame = self.frames_pushed.is_multiple_of(self.needs.detect_every);
        let seq = self.frames_pushed;
        self.frames_pushed += 1;
        if let Some(mut refiner) = self.refiner.take() {
            // At most lookahead + 1 frames are in flight: no send ever blocks for long.
            let needs = self.needs;
            self.mog2_worker = Some(Worker::spawn(
                "mog2",
                lookahead + 1,
                move |(seq, frame): (u64, Frame)| {
                    let prepared = prepare(&mut refiner, needs, seq, &frame.image);
                    (seq, frame, prepared)
                },
            )?);
        }
        if detection_frame && let Some(mut detector) = self.detector.take() {
            // A detector stays on the worker once it is there.
            self.worker = Some(Worker::spawn(
                "detect",
                2,
                move |(seq, image): (u64, Mat)| {
                    let started = Instant::now();
                    let result = detector.detect(&image);
                    (seq, result, started.elapsed(), detector.times())
                },
            )?);
        }
        if detection_frame && let Some(worker) = &self.worker {
            worker.send((seq, frame.image.try_clone()?))?;
        }
        self.mog2_worker()?.send((seq, frame))?;
        self.pending += 1;
        let mut ready = Vec::new();
        while self.pending > lookahead {
            ready.push(self.process_front()?);
        }
        Ok(ready)
    }

    /// The outputs of every frame pushed and not yet returned, in order.
    pub fn finish(&mut self) -> Result<Vec<FrameOutput>> {
        let mut ready = Vec::new();
        while self.pending > 0 {
            ready.push(self.process_front()?);
        }
        Ok(ready)
    }

    fn mog2_worker(&self) -> Result<&Worker<(u64, Frame), PrepareReply>> {
        self.mog2_worker
            .as_ref()
            .ok_or_else(|| IngestError::Internal("no mog2 thread".to_string()))
    }

    fn process_front(&mut self) -> Result<FrameOutput> {
        let expected = self.frames_processed;
        let waited = Instant::now();
        let (seq, frame, prepared) = self.mog2_worker()?.recv()?;
        self.times.mog2_wait += waited.elapsed();
        self.pending -= 1;
        if seq != expected {
            return Err(IngestError::Internal(format!(
                "the background model of frame {seq} arrived for frame {expected}"
            )));
        }
        let prepared = prepared?;
        let detection_frame = seq.is_multiple_of(self.needs.detect_every);
        let detections = match (&self.worker, detection_frame) {
            (Some(worker), true) => {
                let waited = Instant::now();
                let (seq, result, elapsed, split) = worker.recv()?;
                self.times.detect_wait += waited.elapsed();
                self.times.detect += elapsed;
                self.times.detect_split = split;
                if seq != expected {
                    return Err(IngestError::Internal(format!(
                        "detections of frame {seq} arrived for frame {expected}"
                    )));
                }
                Some(result?)
            }
            _ => None,
        };
        self.process_frame(&frame, prepared, detections)
    }

    /// One frame, its background model prepared; `detected` is the detector's output for
    /// it when it ran elsewhere.
    fn process_frame(
        &mut self,
        frame: &Frame,
        prepared: Prepared,
        detected: Option<Vec<Detection>>,
    ) -> Result<FrameOutput> {
        let image = &frame.image;
        let Prepared {
            gray,
            foreground,
            regions,
            mog2,
            regions_time,
        } = prepared;
        self.times.mog2 += mog2;
        self.times.regions += regions_time;
        self.times.frames += 1;
        let detection_frame = self
            .frames_processed
            .is_multiple_of(self.needs.detect_every);
        self.frames_processed += 1;

        let mut output = FrameOutput {
            frame_index: frame.index,
            t_s: frame.t_s,
            detections: Vec::new(),
            refined: Vec::new(),
            track_points: Vec::new(),
            detection_frame,
        };
        if !detection_frame {
            let t = Instant::now();
            output.track_points =
                self.tracker
                    .step_with_gray(image, gray, None, foreground.as_ref())?;
            self.times.track += t.elapsed();
            return Ok(output);
        }

        let threshold = self.params.score_threshold;
        let above = |list: Vec<Detection>| -> Vec<Detection> {
            list.into_iter().filter(|d| d.score >= threshold).collect()
        };
        let regions = regions.unwrap_or_default();
        let has_detector = detected.is_some() || self.detector.is_some() || self.worker.is_some();
        let detections: Vec<Detection> = match (detected, &mut self.detector) {
            (Some(list), _) => above(list),
            (None, Some(detector)) => {
                let t = Instant::now();
                let list = detector.detect(image)?;
                self.times.detect += t.elapsed();
                self.times.detect_split = detector.times();
                above(list)
            }
            (None, None) => {
                let t = Instant::now();
                let list = detections_from_regions(&self.params.motion, &regions);
                self.times.detect += t.elapsed();
                list
            }
        };
        let t = Instant::now();
        let refined = if has_detector && self.params.refine.enabled {
            refine_detections(&self.params.refine, &detections, &regions)
        } else {
            detections.clone()
        };
        self.times.regions += t.elapsed();
        let t = Instant::now();
        output.track_points =
            self.tracker
                .step_with_gray(image, gray, Some(&refined), foreground.as_ref())?;
        self.times.track += t.elapsed();
        output.detections = detections;
        output.refined = refined;
        Ok(output)
    }
}

#[cfg(test)]
mod tests {
    use std::path::PathBuf;

    use super::*;
    use crate::decode::DecodedStream;

    fn shared(relative: &str) -> PathBuf {
        let path = Path::new(
            &std::env::var_os("CARGO_MANIFEST_DIR")
                .expect("cargo and nextest set CARGO_MANIFEST_DIR"),
        )
        .join("../../shared/data")
        .join(relative);
        assert!(
            path.is_file(),
            "shared data file {} is missing",
            path.display()
        );
        path
    }

    fn frames(n: usize) -> Vec<Frame> {
        DecodedStream::spawn(&shared("video/vtest.avi"), &DecodeParams::default())
            .expect("vtest.avi opens")
            .take(n)
            .collect::<Result<Vec<_>>>()
            .expect("vtest.avi decodes")
    }

    fn ort_lib() -> PathBuf {
        std::env::var_os("CROSSWATCH_ORT_LIB")
            .map(PathBuf::from)
            .expect("CROSSWATCH_ORT_LIB names libonnxruntime.so (scripts/setup.sh sets it)")
    }

    fn copy(f: &Frame) -> Frame {
        Frame {
            index: f.index,
            t_s: f.t_s,
            image: f.image.try_clone().expect("clone"),
        }
    }

    fn pushed(pipeline: &mut Pipeline, frames: &[Frame]) -> Vec<FrameOutput> {
        let mut out = Vec::new();
        for f in frames {
            out.extend(pipeline.push(copy(f)).expect("push"));
        }
        out.extend(pipeline.finish().expect("finish"));
        out
    }

    /// Overlapped detection and background model give exactly the outputs of the
    /// sequential pipeline, in order, for the CNN (detection on the worker thread), with and
    /// without box replacement (regions on the `mog2` thread), and for the motion detector.
    #[test]
    fn pushed_frames_give_the_outputs_of_process() {
        let ort_lib = ort_lib();
        let model = shared("models/yolox_nano_416.onnx");
        let frames = frames(45);
        for (k, cnn, replace) in [
            (4, true, false),
            (3, true, false),
            (4, true, true),
            (4, false, false),
        ] {
            let params = PipelineParams {
                detect_every: k,
                refine: RefineParams {
                    enabled: replace,
                    ..RefineParams::default()
                },
                ..PipelineParams::default()
            };
            let detector = || -> Option<Box<dyn Detector + Send>> {
                cnn.then(|| {
                    Box::new(
                        params
                            .yolox_detector(&ort_lib, &model)
                            .expect("YOLOX loads"),
                    ) as Box<dyn Detector + Send>
                })
            };
            let mut sequential = Pipeline::new(detector(), params.clone()).expect("pipeline");
            let expected: Vec<FrameOutput> = frames
                .iter()
                .map(|f| sequential.process(f).expect("process"))
                .collect();
            let mut overlapped = Pipeline::new(detector(), params.clone()).expect("pipeline");
            let got = pushed(&mut overlapped, &frames);
            assert_eq!(got.len(), frames.len());
            let detections: usize = expected.iter().map(|o| o.detections.len()).sum();
            assert!(detections > 20, "k = {k}: only {detections} detections");
            let points: usize = expected.iter().map(|o| o.track_points.len()).sum();
            assert!(points > 20, "k = {k}: only {points} track points");
            for (a, b) in expected.iter().zip(&got) {
                assert_eq!(a, b, "k = {k}, cnn {cnn}: frame {} differs", a.frame_index);
            }
            let times = overlapped.stage_times();
            assert_eq!(times.frames, frames.len() as u64);
            assert!(overlapped.process(&frames[0]).is_err(), "no mixing");
        }
    }

    /// A restarted pipeline keeps its detector and gives the outputs of a new one: the
    /// same frames pushed again give the same outputs, for the CNN and for the motion
    /// detector; a restart with frames in flight is refused.
    #[test]
    fn a_restarted_pipeline_gives_the_outputs_of_a_new_one() {
        let ort_lib = ort_lib();
        let model = shared("models/yolox_nano_416.onnx");
        let frames = frames(30);
        for cnn in [true, false] {
            let params = PipelineParams::default();
            let detector = cnn.then(|| {
                Box::new(
                    params
                        .yolox_detector(&ort_lib, &model)
                        .expect("YOLOX loads"),
                ) as Box<dyn Detector + Send>
            });
            let mut pipeline = Pipeline::new(detector, params).expect("pipeline");
            let first = pushed(&mut pipeline, &frames);
            let points: usize = first.iter().map(|o| o.track_points.len()).sum();
            assert!(points > 20, "cnn {cnn}: only {points} track points");
            pipeline.restart().expect("restart");
            assert_eq!(pipeline.frames_processed(), 0);
            let second = pushed(&mut pipeline, &frames);
            assert_eq!(first, second, "cnn {cnn}: a restart changed the outputs");
            assert_eq!(pipeline.stage_times().frames, frames.len() as u64);

            pipeline.restart().expect("restart");
            pipeline.push(copy(&frames[0])).expect("push");
            assert!(pipeline.restart().is_err(), "a frame is in flight");
            pipeline.finish().expect("finish");
            pipeline.restart().expect("restart");
            if cnn {
                assert!(
                    pipeline.process(&frames[0]).is_err(),
                    "the detector is on the worker: process would run without it"
                );
            }
        }
    }
}
